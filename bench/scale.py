"""Does `fw run` scale with workers? The wall time of a 2-row x 4-split comparison in one process, with 2 local
workers and on a local Ray cluster of 2 nodes, as ratios measured in one run.

The comparison is two rows of `studies/uci_lp1_methods.yaml` (the LSTM and the GRU head, equal in cost), 4 seeds,
a fixed number of epochs (no early stopping), `train.threads=1` per task: 8 independent tasks. Each setting is the
whole `fw run` command, as a user runs it (imports, the MLflow store and the worker processes' start included);
the Ray cluster (a head and a second node of one CPU each, on this machine) is started before its timed command,
as a user starts it once (`ray start`) for many commands, and shut down after it, so that its own processes are
not alive during the other settings. Beside each wall time the bench prints the splits' own training time summed
(from the MLflow store): when two tasks run at once on this virtual machine that sum grows on some runs (the two
vCPUs do not always give two cores' worth of work), which bounds the ratio whatever fw does; the wall time minus
that sum over the tasks run at once is fw's own cost (imports, the workers' start, MLflow). The figures of every setting must be the same (the
bench stops if not). Rounds alternate the order of the settings. Usage:

    python bench/scale.py [--epochs 800] [--repeat 1]

Goal on a 2-core machine: 2 workers >= 1.7x one process; on N cores the ratio grows with N (up to the tasks'
count) as long as the tasks outweigh the workers' start (a few seconds each).
"""

from __future__ import annotations

import argparse
import os
import re
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "uci_lp1_methods.yaml"
ROWS = ["LSTM (2 x 128)", "GRU (2 x 128)"]


def settings(epochs: int) -> list[str]:
    sets = [
        "protocol.seeds=4",
        f"train.epochs={epochs}",
        "train.early_stopping.patience=0",
        "train.threads=1",
        "train.progress=false",
    ]
    return [arg for s in sets for arg in ("--set", s)]


def fw() -> list[str]:
    exe = Path(sys.executable).with_name("fw")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "fw.framework.cli"]


def trained(db: Path) -> float:
    """The splits' own training seconds, summed, of the runs in an MLflow SQLite store."""
    import sqlite3

    with sqlite3.connect(db) as c:
        rows = c.execute(
            "select m.value from metrics m join tags t on m.run_uuid = t.run_uuid "
            "where m.key = 'time_train_s' and t.key = 'fw.split'"
        ).fetchall()
    return float(sum(v for (v,) in rows))


def command(folder: Path, name: str, executor: list[str], epochs: int) -> tuple[float, list[str]]:
    """(wall seconds, the -q result lines: one per row with its mean ± std)."""
    cmd = [
        *fw(),
        "run",
        str(STUDY),
        "--rows",
        *ROWS,
        "-q",
        "--tracking-uri",
        f"sqlite:///{folder / name}.db",
        *settings(epochs),
        *executor,
    ]
    start = time.perf_counter()
    done = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    lines = [re.sub(r"\s+\(run \w+\)$", "", line) for line in done.stdout.splitlines() if " f1_weighted " in line]
    return wall, lines


def ray_cluster():
    """A head and one more node with 1 CPU each on this machine; its address."""
    from ray.cluster_utils import Cluster

    if "RAY_AUTH_TOKEN_PATH" not in os.environ:
        token = Path(tempfile.mkdtemp()) / "token"
        token.write_text(secrets.token_hex(32))
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    return cluster


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--epochs",
        type=int,
        default=800,
        help="per split: a split of about 16 s on an idle core, longer than a worker's start (at 100 epochs a "
        "split takes 3 s and the workers' start outweighs it)",
    )
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    load_before = os.getloadavg()[0]
    walls: dict[str, list[float]] = {"1 process": [], "2 workers": [], "ray, 2 nodes": []}
    train: dict[str, list[float]] = {k: [] for k in walls}
    results: dict[str, list[str]] = {}
    executors: dict[str, list[str] | None] = {"1 process": [], "2 workers": ["--workers", "2"], "ray, 2 nodes": None}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            order = list(executors) if r % 2 == 0 else list(reversed(executors))
            for name in order:
                folder = Path(tmp) / f"r{r}"
                folder.mkdir(exist_ok=True)
                stem = name.split(",")[0].replace(" ", "-")  # the setting's MLflow store: folder/stem.db
                cluster = ray_cluster() if executors[name] is None else None
                try:
                    executor = ["--executor", f"ray:{cluster.address}"] if cluster is not None else executors[name]
                    wall, lines = command(folder, stem, executor, args.epochs)
                finally:
                    if cluster is not None:
                        cluster.shutdown()
                walls[name].append(wall)
                train[name].append(trained(folder / f"{stem}.db"))
                results.setdefault(name, lines)
                print(
                    f"  round {r + 1}: {name}: {wall:.1f} s, the splits' training {train[name][-1]:.1f} s summed  "
                    f"({'; '.join(lines)})",
                    flush=True,
                )
    reference = results["1 process"]
    for name, lines in results.items():
        if lines != reference:
            raise SystemExit(f"the figures differ: {name} gave {lines}, one process {reference}")
    one = np.array(walls["1 process"])
    print(
        f"ratio wall time, 1 process / 2 workers: {np.median(one / np.array(walls['2 workers'])):.2f}   "
        f"(goal >= 1.7 on 2 cores)"
    )
    print(f"ratio wall time, 1 process / ray (2 nodes x 1 CPU): {np.median(one / np.array(walls['ray, 2 nodes'])):.2f}")
    work = {k: float(np.median(v)) for k, v in train.items()}
    print(
        f"  the splits' training summed: 1 process {work['1 process']:.1f} s, 2 workers {work['2 workers']:.1f} s, "
        f"ray {work['ray, 2 nodes']:.1f} s (two at once cost {work['2 workers'] / work['1 process']:.2f}x the work of "
        f"one; the best ratio these cores allowed: {2 * work['1 process'] / work['2 workers']:.2f}); fw's own time "
        f"beside the training: 1 process {np.median(one) - work['1 process']:.1f} s, 2 workers "
        f"{np.median(walls['2 workers']) - work['2 workers'] / 2:.1f} s"
    )
    print(
        f"  wall time 1 process {np.median(one):.1f} s, 2 workers {np.median(walls['2 workers']):.1f} s, ray "
        f"{np.median(walls['ray, 2 nodes']):.1f} s (2 rows x 4 splits x {args.epochs} epochs; median of "
        f"{args.repeat} round(s)); the figures are the same in all three; 1-min load average "
        f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
