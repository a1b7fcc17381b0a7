"""Simulated episodes per minute at a given image size, with 1 and with 2 worker processes.

Both runs write the same deterministic set (so they do the same work); the ratio shows what the
second worker buys on this machine. Usage: python bench/sim_rate.py [--episodes 8] [--image-size 224]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fw.plugins.datasets.sim import SimConfig, generate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            config = SimConfig(episodes=args.episodes, seed=args.seed, image_size=args.image_size, workers=workers)
            start = time.perf_counter()
            generate(Path(tmp) / "set", config, progress=False)
            rates[workers] = args.episodes / (time.perf_counter() - start) * 60
    print(f"sim-tabletop, {args.episodes} episodes (Table 6.1 shares), {args.image_size} x {args.image_size} frames:")
    for workers, rate in rates.items():
        print(f"  {workers} worker(s): {rate:6.2f} episodes/min")
    print(f"  ratio 2 / 1 workers: {rates[2] / rates[1]:.2f}")


if __name__ == "__main__":
    main()
