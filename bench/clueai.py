"""CLUE-AI speed, measured in one run against baselines of the same run:

(a) frozen-feature extraction: frames/s through fw's efficientnet-lite0 encoder (preprocessing,
    batching per episode) vs plain code for the same preprocessing and network in every way that may be
    fastest on this CPU (inference mode; all frames in batches of 2, 4, 8 or 32; contiguous or channels-last),
    the fastest of them as the reference (goal: fw / best >= 0.95); and the frames/s as a share of this
    machine's float32 matmul peak, measured in the same run, given the network's FLOPs a frame;
(b) training: fw's time per epoch (Lightning, on the cached features) vs a hand-written PyTorch
    loop over the same features, model, batch size and optimiser (goal: ratio <= 1.1);
(c) a second seed: the wall time of fitting seed 1 after seed 0 filled the feature cache,
    as a speed-up over seed 0.

Usage: python bench/clueai.py [--episodes 24] [--frames 20] [--epochs 10]
"""

from __future__ import annotations

import argparse
import copy
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fw.framework.cache import FeatureCache
from fw.framework.compose import compose
from fw.framework.episodes import Episode, Stream
from fw.framework.batches import EpisodeData, make_loader
from fw.framework.pipeline import Pipeline
from fw.framework.registry import load_registry
from fw.framework.studyfile import study_from_dict


def episodes(n: int, frames: int, size: int = 128) -> list[Episode]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        label = ("safe", "LOC", "DIS")[i % 3]
        imgs = [rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for _ in range(frames)]
        grip = np.stack([np.full(50, 0.08), rng.normal(5, 1, 50), np.full(50, 0.3)], axis=1)
        streams = {
            "frames": Stream("frames", np.arange(frames) * 0.5, imgs),
            "audio": Stream.audio(rng.normal(0, 0.1, 16000 * 3).astype(np.float32), 16000),
            "gripper": Stream("gripper", np.arange(50) * 0.1, grip, columns=["opening", "force", "laser"]),
        }
        out.append(Episode(f"b{i:03d}", label, streams, onset=None, meta={}))
    return out


def matmul_peak(size: int = 1024, repeat: int = 5) -> float:
    """This machine's float32 matmul rate (FLOP/s) at torch's threads: the best of ``repeat`` size^3 products."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best


def frame_flops(net: torch.nn.Module, pixels: np.ndarray) -> float:
    """FLOPs of one frame through the network (torch's counter: 2 per multiply-add of convolutions and matmuls)."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        net(torch.from_numpy(pixels[:1]))
    return float(counter.get_total_flops())


def plain_variants(net: torch.nn.Module, preprocess, frames: list) -> dict[str, float]:
    """The same preprocessing and network as plain code, every way that may be fastest on this CPU: inference
    mode, all frames of all episodes in batches of 2 to 32 (small batches were fastest on a 2-core CPU: their
    activations stay in cache and below glibc's mmap threshold), contiguous or channels-last tensors. Seconds each."""
    out = {}
    for layout in ("contiguous", "channels-last"):
        fmt = torch.channels_last if layout == "channels-last" else torch.contiguous_format
        net.to(memory_format=fmt)
        for batch in (2, 4, 8, 32):
            start = time.perf_counter()
            with torch.inference_mode():
                for i in range(0, len(frames), batch):
                    net(torch.from_numpy(preprocess(frames[i : i + batch])).contiguous(memory_format=fmt))
            out[f"inference_mode, batch {batch}, {layout}"] = time.perf_counter() - start
    return out


def bench_extraction(eps: list[Episode], repeat: int) -> dict:
    enc = load_registry().build("encoder", "efficientnet-lite0", {})  # fw's defaults
    net = copy.deepcopy(enc.network())  # the plain variants change its layout; fw keeps its own
    frames = [f for ep in eps for f in ep.streams["frames"].data]
    enc.transform(eps[0].streams["frames"])  # warm-up (threads, allocator)
    plain_variants(net, enc.preprocess, frames[:64])
    fw_times, plain = [], {}
    for _ in range(repeat):  # interleaved: fw, then every plain variant, each round
        start = time.perf_counter()
        for ep in eps:
            enc.transform(ep.streams["frames"])
        fw_times.append(time.perf_counter() - start)
        for k, v in plain_variants(net, enc.preprocess, frames).items():
            plain.setdefault(k, []).append(v)
    best = min(plain, key=lambda k: np.median(plain[k]))
    threads = torch.get_num_threads()
    return {
        "frames": len(frames),
        "fw": len(frames) / float(np.median(fw_times)),
        "plain": {k: len(frames) / float(np.median(v)) for k, v in plain.items()},
        "best": best,
        "flops": frame_flops(net, enc.preprocess(frames[:1])),
        "peak": matmul_peak(),
        "threads": threads,
    }


def study(epochs: int) -> dict:
    return {
        "name": "bench-clueai",
        "data": {"source": "episodes", "params": {"path": "."}},
        "streams": {
            "vision": {
                "modality": "frames",
                "encoders": ["efficientnet-lite0", {"lstm": {"hidden": 128, "layers": 1, "attention": True}}],
            },
            "audio": {"modality": "audio", "encoders": ["mfcc", "mfcc-cnn"]},
            "gripper": {
                "modality": "gripper",
                "encoders": [{"channels": {"names": ["opening", "force"]}}, "standardize", "gripper-cnn"],
            },
        },
        "fusion": "late-concat",
        "head": {"mlp": {"hidden": [256], "dropout": 0.4}},
        "train": {
            "epochs": epochs,
            "lr": 1e-4,
            "batch_size": 8,
            "val_fraction": 0.0,
            "progress": False,
            "early_stopping": {"patience": 0},
        },
    }


def hand_loop(pipe: Pipeline, feats: dict, y: np.ndarray, epochs: int, batch: int) -> float:
    torch.manual_seed(0)
    model = pipe.build_model(feats)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    loader = make_loader(EpisodeData(feats, list(y)), batch, shuffle=True, seed=0)
    loss_fn = torch.nn.CrossEntropyLoss()
    times = []
    for _ in range(epochs):
        start = time.perf_counter()
        model.train()
        for b in loader:
            loss = loss_fn(model(b["inputs"]), b["y"])
            opt.zero_grad()
            loss.backward()
            opt.step()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=24)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--extraction-only", action="store_true", help="only (a)")
    args = ap.parse_args()
    torch.set_num_threads(torch.get_num_threads())
    eps = episodes(args.episodes, args.frames)

    x = bench_extraction(eps, args.repeat)
    best = x["plain"][x["best"]]
    print(
        f"(a) extraction, efficientnet-lite0, {x['frames']} frames, torch threads {x['threads']}, median of "
        f"{args.repeat} interleaved rounds: fw {x['fw']:.1f} frames/s; plain code "
        + ", ".join(f"{k} {v:.1f}" for k, v in x["plain"].items())
        + " frames/s"
    )
    print(f"    ratio fw / best plain ({x['best']}): {x['fw'] / best:.3f} (goal >= 0.95)")
    gflop = x["flops"] / 1e9
    print(
        f"    {gflop:.3f} GFLOP a frame; matmul peak measured now {x['peak'] / 1e9:.1f} GFLOP/s: fw reaches "
        f"{x['fw'] * x['flops'] / 1e9:.1f} GFLOP/s = {x['fw'] * x['flops'] / x['peak'] * 100:.0f} % of it "
        f"(the best plain {best * x['flops'] / x['peak'] * 100:.0f} %); 1-min load average {os.getloadavg()[0]:.1f} "
        f"on {os.cpu_count()} cores"
    )
    if args.extraction_only:
        return

    with tempfile.TemporaryDirectory() as tmp:
        plan = compose(study_from_dict(study(args.epochs)))
        classes = ["safe", "LOC", "DIS"]
        cache = FeatureCache(Path(tmp))
        start = time.perf_counter()
        first = Pipeline(plan, classes, "safe", 0, "bench", cache).fit(eps)
        cold = time.perf_counter() - start
        start = time.perf_counter()
        second = Pipeline(plan, classes, "safe", 1, "bench", FeatureCache(Path(tmp))).fit(eps)
        warm = time.perf_counter() - start
        fw_epoch = float(np.median([r["epoch_seconds"] for r in second.history]))
        feats = second.features(eps)
        y = np.array([classes.index(e.label) for e in eps])
        hand_epoch = hand_loop(second, feats, y, args.epochs, 8)
    print(
        f"(b) training: fw {fw_epoch * 1000:.1f} ms/epoch, hand-written loop {hand_epoch * 1000:.1f} ms/epoch "
        f"-> ratio {fw_epoch / hand_epoch:.3f} (goal <= 1.1)"
    )
    print(
        f"(c) second seed: seed 0 (cold cache) {cold:.1f} s, seed 1 (features from the cache) {warm:.1f} s "
        f"-> speed-up {cold / warm:.2f}x; features {first.timing['features_s']:.1f} s vs "
        f"{second.timing['features_s']:.2f} s"
    )


if __name__ == "__main__":
    main()
