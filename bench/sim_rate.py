"""Simulated episodes per minute at a given image size, with 1 and with 2 worker processes, against the floor.

The floor of an episode is what PyBullet alone needs for it: its physics steps (of all its attempts) at the
bare stepping rate plus its camera frames at the bare rendering rate, both measured in this run on the
simulator's own scene (its table, its Panda and one 5 cm block: `stepSimulation` alone, and the camera's
`getCameraImage` call alone at this image size). Generation at 1.0 of the floor would mean the sensors,
the skills, the audio, writing the files and any scene richer than the bare one cost nothing. A second
floor replaces the bare stepping by the time `stepSimulation` really took in the episodes (a pile of 60
beads costs the solver more than one block): what is left above it is fw's own work.

The bare rates are measured just before and just after each generation run and averaged (the machine is
shared); the 1-worker figures are in CPU seconds of this process (wall seconds beside them), which a
shared machine's load does not inflate. Both runs write the same deterministic set; the 2 / 1 ratio (wall)
shows what the second worker buys. Usage: python bench/sim_rate.py [--episodes 8] [--image-size 224]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import fw.plugins.datasets.sim.world as sim_world
from fw.framework.dataformat import read_manifest
from fw.plugins.datasets.sim import SimConfig, generate
from fw.plugins.datasets.sim.sensors import Recorder
from fw.plugins.datasets.sim.world import TABLE_Z, World


class _TimedPyBullet:
    """pybullet as the simulator's world module sees it, with the CPU time spent in stepSimulation summed."""

    def __init__(self, module):
        self._module, self.seconds = module, 0.0

    def __getattr__(self, name):
        return getattr(self._module, name)

    def stepSimulation(self, *args, **kwargs):
        start = time.process_time()
        try:
            return self._module.stepSimulation(*args, **kwargs)
        finally:
            self.seconds += time.process_time() - start


def bare_rates(image_size: int, clock, steps: int = 1200, frames: int = 30) -> tuple[float, float]:
    """Physics steps/s and camera frames/s of PyBullet alone on the simulator's scene (arm, table, a block)."""
    p = sim_world.p
    rng = np.random.default_rng(0)
    world = World.create(rng)
    try:
        world.block("cube", (0.5, 0.0), 0.05, [0.8, 0.2, 0.2, 1.0])
        rec = Recorder(world, rng, image_size)
        for _ in range(60):  # let the block land
            p.stepSimulation(physicsClientId=world.client)
        start = clock()
        for _ in range(steps):
            p.stepSimulation(physicsClientId=world.client)
        step_rate = steps / (clock() - start)
        rec._render(world, 0.0)
        start = clock()
        for _ in range(frames):
            rec._render(world, 0.0)
        frame_rate = frames / (clock() - start)
        assert world.pose("cube")[0][2] > TABLE_Z  # the block rests on the table, in the camera's view
    finally:
        world.close()
    return step_rate, frame_rate


def run(args, workers: int, clock) -> dict:
    before = bare_rates(args.image_size, clock)
    timed = _TimedPyBullet(sim_world.p)
    sim_world.p = timed
    try:
        with tempfile.TemporaryDirectory() as tmp:
            config = SimConfig(episodes=args.episodes, seed=args.seed, image_size=args.image_size, workers=workers)
            start, wall = clock(), time.perf_counter()
            out = generate(Path(tmp) / "set", config, progress=False)
            seconds, wall = clock() - start, time.perf_counter() - wall
            manifest = read_manifest(out)
    finally:
        sim_world.p = timed._module
    after = bare_rates(args.image_size, clock)
    step_rate, frame_rate = (before[0] + after[0]) / 2, (before[1] + after[1]) / 2
    episodes = [
        (e["id"], e["label"], e["sim"]["task"], e["sim"]["steps"], e["sim"]["frames"]) for e in manifest["episodes"]
    ]
    floor = sum(s / step_rate + f / frame_rate for *_, s, f in episodes)
    frames = sum(f for *_, f in episodes)
    return {
        "seconds": seconds,
        "wall": wall,
        "steps/s": step_rate,
        "frames/s": frame_rate,
        "episodes": episodes,
        "floor": floor,
        "physics": timed.seconds,
        "own floor": timed.seconds + frames / frame_rate,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    one = run(args, 1, time.process_time)  # one process: its CPU time is the work
    two = run(args, 2, time.perf_counter)  # two processes: wall time
    n = args.episodes
    print(f"sim-tabletop, {n} episodes (Table 6.1 shares), {args.image_size} x {args.image_size} frames:")
    print(
        f"  bare PyBullet on the simulator's scene: {one['steps/s']:,.0f} steps/s, {one['frames/s']:,.1f} frames/s"
        f" (CPU time; wall in the 2-worker run: {two['steps/s']:,.0f} steps/s, {two['frames/s']:,.1f} frames/s)"
    )
    print("  floor of each episode = its steps / bare steps/s + its frames / bare frames/s (all its attempts):")
    for eid, label, task, steps, frames in one["episodes"]:
        print(
            f"    {eid} {label:5s} {task:11s} {steps:6d} steps {frames:4d} frames  floor "
            f"{steps / one['steps/s'] + frames / one['frames/s']:6.2f} s"
        )
    rate = n / one["seconds"] * 60
    print(
        f"  1 worker: {rate:6.2f} episodes/min of CPU ({n / one['wall'] * 60:.2f} wall); "
        f"floor {n / one['floor'] * 60:6.2f} episodes/min; generation / floor: {one['floor'] / one['seconds']:.2f}"
    )
    print(
        f"    stepSimulation took {one['physics']:.1f} s in the episodes against {one['floor'] - sum(f for *_, f in one['episodes']) / one['frames/s']:.1f} s"
        f" at the bare rate; floor with the episodes' own physics: generation / floor {one['own floor'] / one['seconds']:.2f}"
    )
    rate2 = n / two["wall"] * 60
    print(
        f"  2 workers: {rate2:6.2f} episodes/min (wall); floor on 2 cores {2 * n / two['floor'] * 60:6.2f} "
        f"episodes/min; generation / floor: {two['floor'] / 2 / two['wall']:.2f}"
    )
    print(f"  ratio 2 / 1 workers (wall): {one['wall'] / two['wall']:.2f}")


if __name__ == "__main__":
    main()
