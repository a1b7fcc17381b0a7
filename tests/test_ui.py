"""`fw ui` serves the MLflow UI on 127.0.0.1 over a study's store."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from conftest import ROOT
from fw.framework.runner import run
from fw.framework.studyfile import load_study


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(url: str, timeout: float = 90) -> bytes:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                return r.read()
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def test_fw_ui_serves_the_study_store(tmp_path):
    run(
        load_study(
            ROOT / "studies" / "uci_lp1_lstm.yaml", ["protocol.seeds=1", "train.epochs=2", "train.progress=false"]
        ),
        console=None,
    )
    port = free_port()
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("fw")), "ui", "--port", str(port)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        page = wait_for(f"http://127.0.0.1:{port}/")
        assert b"<html" in page.lower()
        req = urllib.request.Request(
            f"http://127.0.0.1:{port}/api/2.0/mlflow/experiments/search",
            data=json.dumps({"max_results": 10}).encode(),
            headers={"Content-Type": "application/json"},
        )
        with urllib.request.urlopen(req, timeout=10) as r:
            names = [e["name"] for e in json.load(r)["experiments"]]
        assert "uci-lp1-lstm" in names
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def test_fw_ui_opens_the_optuna_dashboard_over_a_tune_storage(tmp_path):
    import optuna

    study = optuna.create_study(
        storage=f"sqlite:///{tmp_path / 'optuna.db'}", study_name="uci-lp1-lstm", direction="maximize"
    )
    study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=2)
    port = free_port()
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("fw")), "ui", "--optuna", "optuna.db", "--port", str(port)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        studies = json.loads(wait_for(f"http://127.0.0.1:{port}/api/studies"))
        found = studies["studies"] if isinstance(studies, dict) and "studies" in studies else studies
        assert "uci-lp1-lstm" in json.dumps(found), studies
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def test_fw_ui_turns_mlflow_job_execution_off(monkeypatch):
    from fw.framework import cli, serve

    seen = {}
    monkeypatch.setattr(serve, "serve_until_stopped", lambda cmd, env: seen.update(cmd=cmd, env=env))
    cli.main(["ui", "--port", "5999"])
    assert seen["env"]["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] == "false"
    assert seen["cmd"][1:4] == ["-m", "fw.framework.tracking", "ui"]


def test_the_ui_server_sets_up_mlflow_as_mlflow_ui_does_in_one_process(tmp_path, monkeypatch):
    """serve_ui: the stores initialised (a new SQLite file gets MLflow's tables), MLflow's app served by uvicorn
    with one worker on 127.0.0.1, the job execution off."""
    import sqlite3

    import uvicorn

    from fw.framework import tracking

    seen = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: seen.update(app=app, **kw))
    for key in (
        "MLFLOW_SERVER_ENABLE_JOB_EXECUTION",
        "_MLFLOW_SERVER_FILE_STORE",
        "_MLFLOW_SERVER_ARTIFACT_ROOT",
        "_MLFLOW_SERVER_REGISTRY_STORE",
        "_MLFLOW_SERVER_SERVE_ARTIFACTS",
        "_MLFLOW_SGI_NAME",
    ):
        monkeypatch.delenv(key, raising=False)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.serve_ui(uri, 5998)
    assert seen["app"] == "mlflow.server.fastapi_app:app"
    assert (seen["host"], seen["port"], seen["workers"]) == ("127.0.0.1", 5998, 1)
    assert os.environ["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] == "false"
    assert os.environ["_MLFLOW_SERVER_FILE_STORE"] == uri
    assert os.environ["_MLFLOW_SERVER_ARTIFACT_ROOT"] == (tmp_path / "mlruns").as_uri()
    with sqlite3.connect(tmp_path / "mlflow.db") as db:
        tables = {r[0] for r in db.execute("select name from sqlite_master where type='table'")}
    assert {"experiments", "runs", "metrics"} <= tables


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_sigterm_to_fw_ui_alone_stops_the_server_and_its_workers(tmp_path):
    """Only fw's own pid gets the signal (as a service manager or `kill PID` sends it): the whole MLflow
    process group it started must go, and nothing may stay listening."""
    port = free_port()
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("fw")), "ui", "--port", str(port)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_for(f"http://127.0.0.1:{port}/")
        children = subprocess.run(
            ["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True
        ).stdout.split()
        assert children  # the server runs in a process of its own
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
        assert not _listening(port)
        for pid in children:  # the server's group is gone: killpg finds nobody
            try:
                os.killpg(int(pid), 0)
                alive = True
            except ProcessLookupError:
                alive = False
            assert not alive, f"process group {pid} survived fw ui"
    finally:
        if proc.poll() is None:
            proc.kill()


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def test_kill_9_of_fw_ui_takes_its_server_and_workers_with_it(tmp_path):
    """SIGKILL cannot be caught: the keeper in the server's group sees fw gone and stops the group."""
    port = free_port()
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("fw")), "ui", "--port", str(port)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_for(f"http://127.0.0.1:{port}/")
        (keeper,) = subprocess.run(
            ["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True
        ).stdout.split()
        assert _group_alive(int(keeper))
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 30
        while (_group_alive(int(keeper)) or _listening(port)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _listening(port), "the server outlived fw ui"
        assert not _group_alive(int(keeper)), "a process of the server's group outlived fw ui"
    finally:
        if proc.poll() is None:
            proc.kill()
