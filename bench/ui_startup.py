"""`fw ui` start-up against `mlflow ui` (the command fw ui ran before), measured in one run, alternately:

for each, the wall time from the command to the first page and to the first API answer (experiments/search), the
CPU seconds the processes spent until then (user + system of every process of the server's tree: what the start-up
costs, whatever the load), and their resident memory in all. Both serve the same SQLite store, with MLflow's job
execution off and one worker. Prints each start and the medians, with the ratios fw / mlflow ui, and the load.

Usage: python bench/ui_startup.py [--repeats 3] [--store DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

TICK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tree(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            kids = []
        todo.extend(int(k) for k in kids)
    return out


def cpu_and_rss(pid: int) -> tuple[float, float]:
    """CPU seconds (user + system, with the children that ended) and resident MB of the process tree."""
    cpu = rss = 0.0
    for p in tree(pid):
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            cpu += sum(int(x) for x in fields[11:15]) / TICK  # utime stime cutime cstime
            status = Path(f"/proc/{p}/status").read_text()
        except OSError:
            continue
        rss += next((int(l.split()[1]) for l in status.splitlines() if l.startswith("VmRSS:")), 0) / 1024
    return cpu, rss


def answers(url: str, data: bytes | None = None) -> bool:
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status == 200
    except OSError:
        return False


def start(cmd: list[str], env: dict[str, str], port: int, cwd: Path) -> dict[str, float]:
    began = time.monotonic()
    proc = subprocess.Popen(
        cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        base = f"http://127.0.0.1:{port}"
        while not answers(base + "/"):
            if proc.poll() is not None or time.monotonic() - began > 300:
                raise SystemExit(f"the server did not start: {' '.join(cmd)}")
            time.sleep(0.05)
        page = time.monotonic() - began
        while not answers(base + "/api/2.0/mlflow/experiments/search", json.dumps({"max_results": 5}).encode()):
            time.sleep(0.05)
        api = time.monotonic() - began
        cpu, rss = cpu_and_rss(proc.pid)
        return {"page_s": page, "api_s": api, "cpu_s": cpu, "rss_mb": rss}
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=60)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--store", help="folder with an mlflow.db to serve (default: a new, empty one)")
    args = ap.parse_args()
    folder = Path(args.store or tempfile.mkdtemp(prefix="fw-ui-bench-")).resolve()
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    fw_exe = str(Path(sys.executable).with_name("fw"))
    kinds = {
        "fw ui": lambda port: [fw_exe, "ui", "--port", str(port)],
        "mlflow ui": lambda port: [
            sys.executable,
            "-m",
            "mlflow",
            "ui",
            "--backend-store-uri",
            uri,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
        ],
    }
    seen: dict[str, list[dict[str, float]]] = {k: [] for k in kinds}
    print(f"store {uri}; load before: {os.getloadavg()[0]:.2f}")
    for i in range(args.repeats):
        for name, cmd in kinds.items():
            port = free_port()
            r = start(cmd(port), env, port, folder)
            seen[name].append(r)
            print(
                f"{i + 1}/{args.repeats} {name:9s}: first page {r['page_s']:5.1f} s, API {r['api_s']:5.1f} s, "
                f"CPU {r['cpu_s']:4.1f} s, {r['rss_mb']:4.0f} MB (load {os.getloadavg()[0]:.2f})",
                flush=True,
            )
    med = {name: {k: statistics.median(r[k] for r in rows) for k in rows[0]} for name, rows in seen.items()}
    for name, m in med.items():
        print(
            f"median {name:9s}: first page {m['page_s']:5.1f} s, API {m['api_s']:5.1f} s, CPU {m['cpu_s']:4.1f} s, "
            f"{m['rss_mb']:4.0f} MB"
        )
    a, b = med["fw ui"], med["mlflow ui"]
    print(
        f"ratio fw ui / mlflow ui: first page {a['page_s'] / b['page_s']:.2f}, CPU {a['cpu_s'] / b['cpu_s']:.2f}, "
        f"memory {a['rss_mb'] / b['rss_mb']:.2f}; load after: {os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
