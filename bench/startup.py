"""How long the commands that train nothing take to start, against pytest's own start-up in the same run.

Each command runs as a fresh process (`fw` on PATH beside this Python), alternately with the anchor
(`python -m pytest --version`), `--repeats` times; the medians of the wall times, the ratios command / anchor and,
for each command, whether it imported torch, Lightning, MLflow, PyBullet or librosa (checked in a process that runs
the same command through `fw.framework.cli.main` and then lists `sys.modules`). Goal (the house issue): `fw
validate studies/uci_lp1_gru.yaml` and `fw plugins` each within 1.5 s on an idle machine, and none of them imports
torch. Prints the load average, since two shared cores move every figure.

Usage: python bench/startup.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ["torch", "lightning", "mlflow", "pybullet", "librosa"]
COMMANDS = {
    "fw --version": ["--version"],
    "fw plugins": ["plugins"],
    "fw plugins --kind head": ["plugins", "--kind", "head"],
    "fw validate studies/uci_lp1_gru.yaml": ["validate", str(ROOT / "studies" / "uci_lp1_gru.yaml")],
}
ANCHOR = "python -m pytest --version"
GOAL_S = 1.5
GOAL_FOR = ("fw plugins", "fw validate studies/uci_lp1_gru.yaml")


def wall(argv: list[str]) -> float:
    start = time.perf_counter()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    took = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    return took


def imported(args: list[str]) -> list[str]:
    probe = (
        "import sys, io, contextlib\n"
        "from fw.framework.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n        main(sys.argv[1:])\n    except SystemExit:\n        pass\n"
        f"print(__import__('json').dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, cwd=ROOT)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        sys.exit(f"could not probe the imports of fw {' '.join(args)}: {out.stderr.strip()[-300:]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.repeats < 1:
        sys.exit("--repeats must be at least 1")
    fw = str(Path(sys.executable).with_name("fw"))
    if not os.path.exists(fw):
        sys.exit(f"no fw beside {sys.executable}: install fw into this Python (pip install -e .)")
    load = os.getloadavg()
    times: dict[str, list[float]] = {ANCHOR: [], **{name: [] for name in COMMANDS}}
    wall([fw, "--version"])  # a first start warms the file cache for all that follow
    for _ in range(args.repeats):
        times[ANCHOR].append(wall([sys.executable, "-m", "pytest", "--version"]))
        for name, argv in COMMANDS.items():
            times[name].append(wall([fw, *argv]))
    anchor = statistics.median(times[ANCHOR])
    print(f"start-up, median of {args.repeats} (load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} before)")
    print(f"  {ANCHOR:<40} {anchor:6.2f} s  (the anchor)")
    met = True
    for name, argv in COMMANDS.items():
        m = statistics.median(times[name])
        heavy = imported(argv)
        goal = ""
        if name in GOAL_FOR:
            ok = m <= GOAL_S and "torch" not in heavy
            met &= ok
            goal = f"  goal <= {GOAL_S} s, no torch: {'met' if ok else 'NOT met'}"
        print(
            f"  {name:<40} {m:6.2f} s  {m / anchor:5.2f} x anchor  imports {', '.join(heavy) or 'none of ' + '/'.join(HEAVY)}"
            f"{goal}"
        )
    print("all goals met" if met else "goals NOT met (an idle machine is what the goal is stated for: see the load)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
