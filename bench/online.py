"""Does online identification keep up with the sensors, and does a tick cost the same late in an episode?

For the quickstart model (CLUE-AI: EfficientNet-Lite0 features of the frames at 2 fps -> LSTM with
attention, MFCC -> CNN, gripper -> CNN, late fusion, MLP) and the symbol-based LSTM (studies/saif.yaml:
symbols, sound classes, gripper symbols, early-window fusion, 2 x 128 LSTM labelling every step), both
trained briefly on a small simulated set (latency does not depend on how well a model is trained), one
long episode — the set's longest episode played again and again, over 25 s — is given tick by tick (every
100 ms) at the recorded pace (``--speed 1``), as on a robot. The frame CNN runs in its worker thread, off the
tick (``background_lag`` 0.2 s: the decision sees a frame's features 0.2 s after it). Printed, per model, from
this run's own measurements (a first, warm-up run of the episode is not counted):

A third model is a study with a detector (``detect:``, the onset classifier of studies/online_detect.yaml over the
interpreter's predicates, the gripper and the MFCC): its ticks run the detector only (the identifier labels the
history once, at a detection; the threshold is set out of reach here so that every tick is measured).

- per-tick latency p50 and p99 (wall clock: what the decision waits) against the 100 ms frame period (goal:
  p99 / period <= 0.5); the tick's own CPU time p99; for a background encoder its CPU per frame and the share
  of one core it needs (it keeps up when that share is below 1 and a frame takes less than the lag);
- the cost of a tick (its CPU time plus the background CPU of the features it took) around 2 s into the episode
  and at the same moment of a later repetition, about 20 s in (goal: <= 1.2), mean over the +-1 s of ticks,
  median over the repeats. Measured twice: at 2 s literally, and 2 s after the model's first output (the
  symbol-based model outputs nothing for its first ~2 s — early-window fusion waits 2 s for its window —
  so its ticks at 2 s do less work than later ones: a start-up, not a cost that grows).

With ``--no-wait`` the ticks never wait for the frame CNN's worker (``fw monitor --no-wait``): on a loaded
machine the frames' features come late instead.

Usage: python bench/online.py [--data DATASET] [--repeats 3] [--speed 1] [--threads 1] [--no-wait] [--models ...]
(without --data, a 6-episode simulated set at 64 x 64 is made once in the feature cache)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from fw.framework.cache import cache_root
from fw.framework.compose import compose
from fw.framework.episodes import Episode, Stream, storage_of
from fw.framework.dataformat import open_dataset
from fw.framework.messages import LiveEpisode, episode_messages
from fw.framework.monitor import OnlineSettings, run_online
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import load_study

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.1


def small_set() -> Path:
    from fw.plugins.datasets.sim import SimConfig, generate

    config = SimConfig(
        episodes=6, seed=21, classes=["safe", "LOC", "DIS", "EUA"], proportions="uniform", image_size=64, workers=2
    )
    return generate(cache_root() / "bench-online" / config.content_key(), config)


def chained(episodes: list[Episode], at_least_s: float) -> Episode:
    """The episodes one after another on one clock, repeated until the whole lasts ``at_least_s``."""
    parts: dict[str, list[tuple[np.ndarray, object]]] = {}
    offset, order, info = 0.0, [], {}
    while offset < at_least_s:
        for ep in episodes:
            order.append(ep)
            for name, s in ep.streams.items():
                kind = storage_of(s.modality)
                data = np.asarray(s.data) if kind in ("wav", "table") else list(s.data)
                parts.setdefault(name, []).append((np.asarray(s.times) + offset, data))
                info[name] = s
            offset += ep.duration + 0.5
            if offset >= at_least_s:
                break
    streams = {}
    for name, chunks in parts.items():
        s = info[name]
        kind = storage_of(s.modality)
        if kind == "wav":
            rate = s.rate or 16000
            total = int(round((chunks[-1][0][-1] + 1.0 / rate) * rate))
            samples = np.zeros(total, np.float32)
            for times, data in chunks:
                i = int(round(times[0] * rate))
                samples[i : i + len(data)] = data[: max(0, total - i)]
            streams[name] = Stream.audio(samples, rate, start=0.0)
        elif kind == "table":
            streams[name] = Stream(
                s.modality,
                np.concatenate([t for t, _ in chunks]),
                np.concatenate([d for _, d in chunks]),
                columns=s.columns,
            )
        else:
            streams[name] = Stream(
                s.modality, np.concatenate([t for t, _ in chunks]), [x for _, d in chunks for x in d]
            )
    return Episode("chained", episodes[0].label, streams)


def detect_set() -> Path:
    """Enough safe executions for a detector's calibration folds: 8 episodes, half of them safe."""
    from fw.plugins.datasets.sim import SimConfig, generate

    config = SimConfig(episodes=8, seed=22, classes=["safe", "DIS"], proportions="uniform", image_size=64, workers=2)
    return generate(cache_root() / "bench-online" / config.content_key(), config)


# the detector of studies/online_detect.yaml over its streams, beside the quickstart identifier
DETECT = (
    "detect={detector: {onset-classifier: {smooth: 6}}, folds: 2, streams: {symbols: {modality: symbols, encoders: [symbolic]}, "
    "gripper: {modality: gripper, encoders: [{channels: {names: [opening, force]}}, standardize]}, "
    "audio: {modality: audio, encoders: [{mfcc: {hop_ms: 32}}, standardize]}}}"
)


def trained(study_file: str, data: Path, more: list[str] = ()) -> Pipeline:
    study = load_study(
        ROOT / "studies" / study_file,
        [
            "data.source=episodes",
            f"data.params={{path: {data}}}",
            "train.epochs=2",
            "train.threads=1",
            "train.val_fraction=0.0",
            "train.progress=false",
            "protocol.seeds=1",
            "train.prefixes=0",
            *more,
        ],
    )
    plan = compose(study)
    episodes = open_dataset(data)
    pipe = Pipeline(plan, episodes.classes, episodes.safe_class, seed=0, fingerprint=episodes.fingerprint)
    pipe.fit(episodes.episodes)
    return pipe


def _run(pipe: Pipeline, episode: Episode, speed: float | None, wait: bool = True) -> list[dict[str, Any]]:
    modalities = sorted(
        {p.modality for p in pipe.plan.streams.values()}
        | set(pipe.detection.modalities if pipe.detection is not None else ())
    )
    # never stops: every tick is measured (a detector's threshold out of reach, the rule's above 1)
    settings = OnlineSettings(tick=PERIOD_S, threshold=1.01, persistence=1, background_wait=wait)
    if pipe.detection is not None:
        pipe.detection.threshold = float("inf")
    live = LiveEpisode(episode.id, episode_messages(episode, modalities))
    return run_online(pipe, live, settings, stop_at_detection=False, speed=speed)["ticks"][
        :-1
    ]  # the end-of-task flush aside


def measure(
    pipe: Pipeline, episode: Episode, repeats: int, speed: float | None, period: float, wait: bool = True
) -> dict[str, Any]:
    _run(pipe, episode, speed, wait)  # warm-up: lazy imports, first calls, allocator
    lat, cpu, background, waits, behind = [], [], [], [], []
    costs: dict[str, list[tuple[float, float]]] = {"at 2 s": [], "2 s after the first output": []}
    pairs: dict[str, tuple[float, float]] = {}
    for _ in range(repeats):
        ticks = _run(pipe, episode, speed, wait)
        t = np.array([r["t"] for r in ticks])
        ms = np.array([r["latency_ms"] for r in ticks])
        own = np.array([r["cpu_ms"] for r in ticks])
        bg = np.array([r.get("background_cpu_ms", 0.0) for r in ticks])
        waited = np.array([r.get("wait_ms", 0.0) for r in ticks])
        lat.extend(ms[t > 0.5])
        waits.extend(waited[t > 0.5])
        behind.extend(r.get("background_behind", 0) for r in ticks)
        cpu.extend(own[t > 0.5])
        background.extend(bg[bg > 0])
        first = next(r["t"] for r in ticks if r["probs"] is not None or r.get("score") is not None)
        k = max(1, round(18.0 / period))
        for name, early in (("at 2 s", 2.0), ("2 s after the first output", first + 2.0)):
            late = early + k * period
            pairs[name] = (early, late)
            cost = own + bg
            costs[name].append(
                (
                    float(cost[np.abs(t - early) <= 1.0 + 1e-9].mean()),
                    float(cost[np.abs(t - late) <= 1.0 + 1e-9].mean()),
                )
            )
    lat_arr, cpu_arr, bg_arr = np.asarray(lat), np.asarray(cpu), np.asarray(background or [0.0])
    duration = float(episode.duration)
    wait_arr = np.asarray(waits)
    out = {
        "p50": float(np.percentile(lat_arr, 50)),
        "p99": float(np.percentile(lat_arr, 99)),
        "wait_p99": float(np.percentile(wait_arr, 99)),
        "waited": float(np.mean(wait_arr > 1.0)),
        "p99_without_waits": float(np.percentile(lat_arr - wait_arr, 99)),
        "behind": float(np.mean(np.asarray(behind) > 0)),
        "cpu_p99": float(np.percentile(cpu_arr, 99)),
        "first_output": first,
        "background": {
            "p50": float(np.percentile(bg_arr, 50)),
            "p99": float(np.percentile(bg_arr, 99)),
            "share": float(bg_arr.sum() / repeats / 1000 / duration),
        }
        if background
        else None,
        "pairs": {},
    }
    for name, values in costs.items():
        early, late = float(np.median([a for a, _ in values])), float(np.median([b for _, b in values]))
        out["pairs"][name] = (*pairs[name], early, late, late / early)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="an fw data set with frames, audio, gripper and symbols (default: simulated)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of the episode measured (after one warm-up run)")
    ap.add_argument("--speed", default="1", help="pace of the messages: 1 the recorded pace (default), max")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument(
        "--models", nargs="+", default=["quickstart", "saif", "detect"], choices=["quickstart", "saif", "detect"]
    )
    ap.add_argument(
        "--no-wait",
        action="store_true",
        help="ticks never wait for the frame CNN's worker (fw monitor "
        "--no-wait): a late worker delays the frames' features instead",
    )
    args = ap.parse_args(argv)
    import os
    import torch

    torch.set_num_threads(args.threads)
    speed = None if args.speed == "max" else float(args.speed)
    data = Path(args.data) if args.data else small_set()
    episodes = open_dataset(data).episodes
    # one episode played again and again: the tick at 2 s and the one at the same moment of a later repetition,
    # about 20 s in, see the same scene, so only the length of the episode differs
    one = max(episodes, key=lambda e: e.duration)
    long = chained([one], 25.0)
    period = one.duration + 0.5
    print(
        f"episode {one.id} ({one.duration:.1f} s) played again and again until {long.duration:.1f} s, from {data}; "
        f"a tick every {PERIOD_S * 1000:.0f} ms at {'the recorded pace' if speed == 1 else args.speed + 'x'}, "
        f"{args.threads} torch thread(s), {args.repeats} runs after a warm-up; load average "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}"
    )
    ok = True
    names = {
        "quickstart": ("quickstart (CLUE-AI)", "quickstart.yaml", []),
        "saif": ("symbol-based LSTM (saif)", "saif.yaml", []),
        "detect": (
            "onset-classifier detector (online_detect.yaml's; the identifier runs once, at the detection)",
            "quickstart.yaml",
            [DETECT],
        ),
    }
    for key in args.models:
        label, study, more = names[key]
        pipe = trained(study, detect_set() if key == "detect" else data, more)
        torch.set_num_threads(args.threads)  # training set its own
        m = measure(pipe, long, args.repeats, speed, period, wait=not args.no_wait)
        ratio_p99 = m["p99"] / (PERIOD_S * 1000)
        steady = m["pairs"]["2 s after the first output"][4]
        ok &= ratio_p99 <= 0.5 and steady <= 1.2
        print(
            f"{label}: tick latency p50 {m['p50']:.2f} ms, p99 {m['p99']:.2f} ms (the tick's CPU time p99 "
            f"{m['cpu_p99']:.2f} ms); p99 / period = {ratio_p99:.3f} (goal <= 0.5)"
        )
        if m["background"]:
            b = m["background"]
            print(
                f"  frame CNN in its worker thread: CPU per job p99 {b['p99']:.1f} ms, {b['share'] * 100:.1f} % of one "
                f"core; {m['waited'] * 100:.1f} % of the ticks waited for it (> 1 ms; p99 {m['wait_p99']:.1f} ms); "
                f"tick latency p99 without those waits {m['p99_without_waits']:.2f} ms; "
                f"{m['behind'] * 100:.1f} % of the ticks had frames due but not yet encoded"
            )
        print(f"  first output at {m['first_output']:.1f} s")
        for name, (early, late, a, b, r) in m["pairs"].items():
            print(
                f"  tick cost {name}: at {late:.1f} s {b:.2f} ms / at {early:.1f} s {a:.2f} ms = {r:.3f}"
                + (" (goal <= 1.2)" if name != "at 2 s" else "")
            )
    print("all goals met" if ok else "some goal missed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
