"""The MLflow UI, as `fw ui` serves it, in headless Chromium (Debian's chromium driven by Playwright).

The screenshots stay in test-artifacts/ at the project root."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from conftest import ROOT
from fw.framework.runner import run
from fw.framework.studyfile import load_study
from test_ui import free_port, wait_for

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = ROOT / "test-artifacts"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture
def chromium():
    if not Path(CHROMIUM).exists():
        if os.environ.get("FW_REQUIRE_BROWSER") == "1":
            pytest.fail("Chromium is not installed (apt-get install chromium)")
        pytest.skip("Chromium is not installed")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield browser
        browser.close()


@pytest.fixture
def fw_ui(tmp_path):
    """``fw ui`` over the test folder's store, as a user starts it: call it once the runs are logged; it returns
    the base URL when the first page answers, and the server (its whole process group) stops after the test."""
    procs: list[subprocess.Popen] = []

    def start() -> str:
        port = free_port()
        procs.append(
            subprocess.Popen(
                [str(Path(sys.executable).with_name("fw")), "ui", "--port", str(port)],
                cwd=tmp_path,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        )
        base = f"http://127.0.0.1:{port}"
        wait_for(base + "/")
        return base

    ARTIFACTS.mkdir(exist_ok=True)
    yield start
    for proc in procs:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def test_the_ui_shows_the_experiment_and_both_runs_with_their_f_scores(tmp_path, chromium, fw_ui):
    results = [
        run(
            load_study(
                ROOT / "studies" / "uci_lp1_lstm.yaml",
                ["protocol.seeds=1", "train.epochs=4", "train.progress=false", f"train.lr={lr}"],
            ),
            console=None,
        )
        for lr in (1e-3, 1e-2)
    ]
    c = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    base = fw_ui()
    page = chromium.new_page(viewport={"width": 1400, "height": 900})
    page.goto(base + "/#/experiments", wait_until="load")
    page.get_by_text("uci-lp1-lstm").first.wait_for(timeout=60000)
    exp = c.get_experiment_by_name("uci-lp1-lstm")
    page.goto(f"{base}/#/experiments/{exp.experiment_id}/runs", wait_until="load")
    for r in results:
        page.get_by_text(c.get_run(r.run_id).info.run_name).first.wait_for(timeout=60000)
    page.screenshot(path=str(ARTIFACTS / "mlflow-ui-runs.png"))
    page.set_viewport_size({"width": 1400, "height": 1500})
    for i, r in enumerate(results):
        page.goto(f"{base}/#/experiments/{exp.experiment_id}/runs/{r.run_id}", wait_until="load")
        page.get_by_text("f1_weighted").first.wait_for(timeout=60000)
        text = page.inner_text("body")
        value = c.get_run(r.run_id).data.metrics["f1_weighted"]
        assert value == r.summary["case"]["f1_weighted"]["mean"]
        assert f"f1_weighted\n{value}" in text or f"f1_weighted\n{round(value, 4)}" in text
        assert c.get_run(r.run_id).info.run_name in text
        search = page.get_by_placeholder("Search metrics")
        if search.count():
            search.first.fill("f1_weighted")
            search.first.scroll_into_view_if_needed()
        page.screenshot(path=str(ARTIFACTS / f"mlflow-ui-run-{i}.png"))


EXPAND = 'button[data-component-id$="runnamecellrenderer.tsx_46"]'


def test_the_ui_shows_a_comparison_as_one_tree_and_its_table(tmp_path, chromium, fw_ui):
    from fw.framework.comparison import run_variants

    result = run_variants(
        load_study(
            ROOT / "studies" / "uci_lp1_methods.yaml",
            ["protocol.seeds=1", "train.epochs=2", "train.progress=false", "train.threads=1"],
        ),
        rows=["LSTM", "logistic"],
    )
    c = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = c.get_experiment_by_name("uci-lp1-methods")
    parent = c.get_run(result.run_id).info.run_name
    base = fw_ui()
    page = chromium.new_page(viewport={"width": 1400, "height": 900})
    page.goto(f"{base}/#/experiments/{exp.experiment_id}/runs", wait_until="load")
    page.get_by_text(parent).first.wait_for(timeout=60000)
    assert page.get_by_text("LSTM (2 x 128)").count() == 0  # the rows are nested under the comparison run
    page.locator('[role="row"]', has_text=parent).first.locator(EXPAND).click()
    page.get_by_text("LSTM (2 x 128)").first.wait_for(timeout=60000)
    page.get_by_text("logistic regression on pooled stats (classical)").first.wait_for(timeout=60000)
    assert page.get_by_text("seed0").count() == 0  # and each row's split under the row
    page.locator('[role="row"]', has_text="LSTM (2 x 128)").first.locator(EXPAND).click()
    page.get_by_text("seed0").first.wait_for(timeout=60000)
    page.screenshot(path=str(ARTIFACTS / "mlflow-ui-comparison-tree.png"))
    # the comparison table, an MLflow table artifact of the comparison run
    page.goto(
        f"{base}/#/experiments/{exp.experiment_id}/runs/{result.run_id}/artifacts/comparison_table.json",
        wait_until="load",
    )
    page.get_by_text("Wilcoxon signed-rank").first.wait_for(timeout=60000)
    text = page.inner_text("body")
    for label in result.rows:
        assert label in text
    assert "vs_best" in text and "effect_r" in text
    page.screenshot(path=str(ARTIFACTS / "mlflow-ui-comparison-table.png"), full_page=True)
