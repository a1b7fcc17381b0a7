"""Shared fixtures: the real data beside the project, small written data sets, the CLI."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fw.framework.cli import main
from fw.framework.episodes import Episode, Stream
from fw.framework.datawriter import DatasetWriter

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (ROOT / ".." / "shared" / "data").resolve()
UCI = SHARED_DATA / "uci-robot-execution-failures"
TESTS = Path(__file__).resolve().parent


@pytest.fixture(autouse=True)
def _isolated(tmp_path, monkeypatch):
    """Every test works in its own folder: MLflow stores and caches never leak between tests."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("FW_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def fw(capsys):
    """Run the CLI in-process: returns (exit code, stdout, stderr)."""

    def run(*args: str) -> tuple[int, str, str]:
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    return run


def fw_subprocess(*args: str, env: dict | None = None, cwd: Path | None = None, timeout: float = 300):
    """Run the installed `fw` console script as a user would."""
    exe = Path(sys.executable).with_name("fw")
    return subprocess.run(
        [str(exe), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        cwd=cwd,
    )


def install_fake_distribution(site: Path, dist: str, entry_points: dict[str, str], package: Path | None = None) -> Path:
    """What pip leaves in site-packages for a package with entry points (METADATA + entry_points.txt)."""
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[fw]\n" + "".join(f"{k} = {v}\n" for k, v in entry_points.items()))
    if package is not None:
        shutil.copytree(package, site / package.name)
    return site


def make_episode(i: int, label: str, onset: float | None, rng: np.random.Generator, frames: bool = True) -> Episode:
    t_sym = np.arange(6) * 0.5 + rng.uniform(0, 0.01)
    streams = {
        "audio": Stream.audio(rng.normal(0, 0.1, 8000).astype(np.float32), 16000, start=0.0),
        "gripper": Stream("gripper", np.arange(30) * 0.1, rng.normal(size=(30, 2)), columns=["opening", "force"]),
        "symbols": Stream("symbols", t_sym, [{"phase": "pick-started", "exists": {"cube": "yes"}} for _ in t_sym]),
    }
    if frames:
        streams["frames"] = Stream(
            "frames", np.arange(4) * 0.75, [rng.integers(0, 255, (16, 16, 3), dtype=np.uint8) for _ in range(4)]
        )
    return Episode(f"ep{i:03d}", label, streams, onset=onset, group=f"g{i // 2}", meta={"task": "pick"})


def write_dataset(root: Path, n: int = 6, classes=("safe", "LOC", "DIS"), seed: int = 0, frames: bool = True) -> Path:
    rng = np.random.default_rng(seed)
    with DatasetWriter(root, "tiny", list(classes), "safe") as w:
        for i in range(n):
            label = classes[i % len(classes)]
            w.add(make_episode(i, label, None if label == "safe" else 1.2, rng, frames))
    return root


@pytest.fixture
def tiny_dataset(tmp_path) -> Path:
    return write_dataset(tmp_path / "tiny")


def scores_only(per_split: dict) -> dict:
    """A run's per-split results without the wall-clock timings (which differ from run to run)."""
    return {name: {k: v for k, v in r.to_dict().items() if k != "timing"} for name, r in per_split.items()}
