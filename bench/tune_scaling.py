"""Does `fw tune` scale with workers? Trials per second with 2 workers over 1, measured in one run.

Runs `fw tune studies/uci_lp1_lstm.yaml` as real processes sharing one SQLite Optuna storage and one MLflow
store (what `fw tune` does on one machine): once with one worker running all the trials, once with two workers
started together running half each, alternating for ``--repeat`` rounds. The trials are made equal in cost, so
that the two searches (whose samplers draw different values) do the same work: only ``train.lr`` is searched,
a fixed number of epochs (no early stopping, no pruner), each worker at ``train.threads=1`` (2 workers on 2
cores). The headline is the steady rate (from Optuna's storage): workers / the mean duration of the trials after
each worker's first one (which also pays one-time costs: first imports, the MLflow store, the data); the rate from
the first trial's start to the last one's end and the wall time of the whole command are printed beside it. Usage: python bench/tune_scaling.py [--trials 8] [--epochs 15] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "uci_lp1_lstm.yaml"


def settings(epochs: int) -> list[str]:
    sets = [
        f"train.epochs={epochs}",
        "train.early_stopping.patience=0",
        "train.threads=1",
        "train.progress=false",
        "search.pruner=none",
        "search.params={train.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}}",
    ]
    return [arg for s in sets for arg in ("--set", s)]


def fw() -> list[str]:
    exe = Path(sys.executable).with_name("fw")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "fw.framework.cli"]


def search(folder: Path, workers: int, trials: int, epochs: int) -> tuple[float, float, float, int]:
    """(steady trials per second, trials per second between the first start and the last end, wall seconds of
    the command, trials done)."""
    import optuna

    folder.mkdir(parents=True)
    storage = f"sqlite:///{folder / 'optuna.db'}"
    cmd = [
        *fw(),
        "tune",
        str(STUDY),
        "--trials",
        str(trials // workers),
        "--storage",
        storage,
        "--study-name",
        "scaling",
        "--tracking-uri",
        f"sqlite:///{folder / 'mlflow.db'}",
        "-q",
        *settings(epochs),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    start = time.perf_counter()
    procs = []
    for w in range(workers):
        # each worker in its own session, as when started from its own shell: Linux's autogroup scheduler shares
        # the CPU between sessions, so two workers of one session on a busy machine would split one share
        procs.append(
            subprocess.Popen(
                cmd,
                cwd=folder,
                env=env,
                stdout=subprocess.DEVNULL,
                start_new_session=True,
                stderr=open(folder / f"worker{w}.log", "w"),
            )
        )
        if w == 0 and workers > 1:
            time.sleep(1.0)  # the first creates the storage's schema (fw locks it anyway)
    for p in procs:
        if p.wait() != 0:
            raise SystemExit(
                f"fw tune failed, see {folder}/worker*.log:\n" + (folder / "worker0.log").read_text()[-2000:]
            )
    wall = time.perf_counter() - start
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    done = sorted(
        (t for t in optuna.load_study(study_name="scaling", storage=storage).trials if t.datetime_complete),
        key=lambda t: t.datetime_start,
    )
    span = (max(t.datetime_complete for t in done) - min(t.datetime_start for t in done)).total_seconds()
    # a worker's first trial also pays its one-time costs (imports on first use, the MLflow store, the data):
    # the steady rate is over the later ones, each worker running one at a time
    later = [(t.datetime_complete - t.datetime_start).total_seconds() for t in done[workers:]]
    steady = workers / float(np.mean(later)) if later else float("nan")
    return steady, len(done) / span, wall, len(done)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8, help="trials per search (even)")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    rates: dict[int, list[float]] = {1: [], 2: []}
    overall: dict[int, list[float]] = {1: [], 2: []}
    walls: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for workers in (1, 2) if r % 2 == 0 else (2, 1):
                rate, whole, wall, n = search(Path(tmp) / f"r{r}-w{workers}", workers, args.trials, args.epochs)
                rates[workers].append(rate)
                overall[workers].append(whole)
                walls[workers].append(wall)
                print(
                    f"  round {r + 1}: {workers} worker(s): {n} trials, steady {rate * 60:.1f} trials/min, "
                    f"first start to last end {whole * 60:.1f} trials/min, command {wall:.1f} s",
                    flush=True,
                )
    load = os.getloadavg()[0]
    paired = np.median(np.array(rates[2]) / np.array(rates[1]))
    print(
        f"ratio trials/s, 2 workers / 1: {paired:.2f}   (goal >= 1.6; steady rate, after each worker's first "
        f"trial; median of {args.repeat} rounds)"
    )
    print(
        f"  first start to last end (each worker's first trial included): "
        f"{np.median(np.array(overall[2]) / np.array(overall[1])):.2f}; wall time of the command 1 worker "
        f"{np.median(walls[1]):.1f} s, 2 workers {np.median(walls[2]):.1f} s ({args.trials} trials of 3 seeds x "
        f"{args.epochs} epochs); 1-min load average {load:.1f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
