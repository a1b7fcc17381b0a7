"""How much does fw's pipeline cost over the same work done by hand?

On UCI LP1 (88 force/torque recordings of 15 x 6), for the same model, data, batches, epochs and class
weights, it times fw's ``Pipeline.fit`` (fit the encoders, batching, training, history and bookkeeping) against
plain code, and prints the wall-time ratio fw / plain measured in this run:

1. the LSTM 2 x 128 episode head of ``studies/uci_lp1_lstm.yaml`` vs a plain PyTorch loop (the headline);
2. a per-step head: the GRU 2 x 128 of ``uci_lp1_gru.yaml`` with ``decision: majority-vote`` vs a plain loop
   with a per-step cross-entropy;
3. a fit head: ``logreg`` on pooled statistics (the row of ``uci_lp1_methods.yaml``) vs scikit-learn alone
   (the same statistics with numpy, StandardScaler + LogisticRegression).

The plain loops are what one writes by hand at best: the sequences stacked once into one tensor, a seeded
``randperm`` per epoch split into batches, Adam, no data loader, no per-step bookkeeping, and the environment of a
process without Lightning (``as_plain_process``). Both sides run with
the same torch threads (``--threads``, 1 by default: the machine is shared) and are interleaved, fw first in
even rounds and plain first in odd ones; each figure is the median over ``--repeat`` rounds after a warm-up.
Usage: python bench/pipeline_overhead.py [--epochs 30] [--repeat 9] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from sklearn.linear_model import LogisticRegression  # imported before threadpool_limits: it loads scipy's BLAS
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from threadpoolctl import threadpool_limits
from torch import nn

from fw.framework.compose import compose
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import load_study
from fw.framework.training import NVML_CHECK

ROOT = Path(__file__).resolve().parents[1]
POOL = ["mean", "std", "min", "max", "first", "last", "slope"]


def balanced(y: np.ndarray, n: int) -> torch.Tensor:
    counts = np.bincount(y, minlength=n).astype(float)
    return torch.tensor(counts.sum() / (n * counts), dtype=torch.float32)


def plain_recurrent(
    cell: type[nn.Module], x: np.ndarray, y: np.ndarray, n_classes: int, epochs: int, batch: int, seed: int, steps: bool
) -> float:
    """A hand-written loop: 2 x 128 recurrent layers, a linear output (at the last step, or at every step)."""
    start = time.perf_counter()
    torch.manual_seed(seed)
    rnn = cell(x.shape[-1], 128, num_layers=2, batch_first=True)
    out = nn.Linear(128, n_classes)
    opt = torch.optim.Adam([*rnn.parameters(), *out.parameters()], lr=1e-3)
    loss_fn = nn.CrossEntropyLoss(weight=balanced(y, n_classes))
    xt = torch.tensor(x, dtype=torch.float32)
    yt = torch.tensor(y)[:, None].expand(-1, x.shape[1]).contiguous() if steps else torch.tensor(y)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(xt), generator=gen).split(batch):
            h, _ = rnn(xt[idx])
            logits = out(h) if steps else out(h[:, -1])
            loss = loss_fn(logits.reshape(-1, n_classes), yt[idx].reshape(-1))
            opt.zero_grad()
            loss.backward()
            opt.step()
    return time.perf_counter() - start


def pooled(x: np.ndarray) -> np.ndarray:
    """The pool encoder's statistics of every (already standardised) sequence, vectorised with numpy."""
    t = np.arange(x.shape[1], dtype=np.float64)
    t -= t.mean()
    slope = (t[None, :, None] * (x - x.mean(1, keepdims=True))).sum(1) / (t**2).sum()
    return np.concatenate([x.mean(1), x.std(1), x.min(1), x.max(1), x[:, 0], x[:, -1], slope], axis=1)


def plain_logreg(raw: np.ndarray, y: np.ndarray) -> float:
    """scikit-learn alone: standardise the channels, pool, StandardScaler + LogisticRegression (balanced)."""
    start = time.perf_counter()
    flat = raw.reshape(-1, raw.shape[-1])
    x = (raw - flat.mean(0)) / (flat.std(0) + 1e-6)
    model = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000, class_weight="balanced"))
    model.fit(pooled(x), y)
    return time.perf_counter() - start


def as_plain_process(call: Callable[[], float]) -> float:
    """``call()`` in the environment of a process that never imported Lightning: fw's import of it set
    PYTORCH_NVML_BASED_CUDA_CHECK=1, which makes every ``Optimizer.step`` load NVML (fw's own loop undoes that where
    there is no GPU; a hand-written loop never had it)."""
    saved = os.environ.pop(NVML_CHECK, None)
    try:
        return call()
    finally:
        if saved is not None:
            os.environ[NVML_CHECK] = saved


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    threadpool_limits(args.threads)  # numpy's and scipy's BLAS too: L-BFGS on 2 busy BLAS threads is 70x slower
    common = [
        f"train.epochs={args.epochs}",
        "train.val_fraction=0",
        "train.early_stopping.patience=0",
        "train.progress=false",
    ]
    studies = {
        "LSTM 2x128, episode head": load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", common),
        "GRU 2x128, per step + majority vote": load_study(
            ROOT / "studies" / "uci_lp1_gru.yaml", [*common, "decision=majority-vote"]
        ),
        "logreg on pooled stats (fit head)": load_study(
            ROOT / "studies" / "uci_lp1_lstm.yaml",
            [
                *common,
                "head=logreg",
                f"streams.wrench.encoders=[standardize, {{pool: {{stats: [{', '.join(POOL)}]}}}}]",
            ],
        ),
    }
    plans = {k: compose(s) for k, s in studies.items()}
    data = next(iter(plans.values())).dataset.make().open(studies["LSTM 2x128, episode head"].base_dir)
    episodes, classes = data.episodes, data.classes
    raw = np.stack([np.asarray(e.streams["wrench"].data, np.float64) for e in episodes])
    y = np.array([classes.index(e.label) for e in episodes])
    batch = studies["LSTM 2x128, episode head"].train.batch_size
    # the recurrent baselines start from the standardised sequences fw computed (not timed on their side)
    feats = np.stack(
        [
            f.values
            for f in Pipeline(plans["LSTM 2x128, episode head"], classes, data.safe_class).features(episodes, fit=True)[
                "wrench"
            ]
        ]
    )

    def fw_fit(name: str, seed: int) -> float:
        start = time.perf_counter()
        Pipeline(plans[name], classes, data.safe_class, seed=seed).fit(episodes)
        return time.perf_counter() - start

    plain: dict[str, Callable[[int], float]] = {
        "LSTM 2x128, episode head": lambda s: plain_recurrent(
            nn.LSTM, feats, y, len(classes), args.epochs, batch, s, steps=False
        ),
        "GRU 2x128, per step + majority vote": lambda s: plain_recurrent(
            nn.GRU, feats, y, len(classes), args.epochs, batch, s, steps=True
        ),
        "logreg on pooled stats (fit head)": lambda s: plain_logreg(raw, y),
    }
    inner = {"logreg on pooled stats (fit head)": 10}  # a fit of milliseconds: time 10 in a row
    times: dict[str, dict[str, list[float]]] = {k: {"fw": [], "plain": []} for k in plans}
    for r in range(-1, args.repeat):  # round -1 warms up (imports, allocator, threads), not counted
        for name in plans:
            k = inner.get(name, 1)
            sides = [
                ("fw", lambda: sum(fw_fit(name, r + 1 + i) for i in range(k))),
                ("plain", lambda: as_plain_process(lambda: sum(plain[name](r + 1 + i) for i in range(k)))),
            ]
            for side, call in sides if r % 2 == 0 else sides[::-1]:
                t = call()
                if r >= 0:
                    times[name][side].append(t / k)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    # fw and plain of one round ran back to back: their ratio cancels the load's slow drifts; the median over
    # rounds is the figure (the ratio of the median times is printed beside it)
    paired = {k: float(np.median(np.array(v["fw"]) / np.array(v["plain"]))) for k, v in times.items()}
    head = "LSTM 2x128, episode head"
    # the headline's figure is the last number on the first 'ratio' line (what ../shared/acceptance/speed reads)
    print(f"ratio fw / plain (the headline; goal <= 1.05), {head}: {paired[head]:.3f}")
    print(
        f"UCI LP1, {len(episodes)} episodes, {args.epochs} epochs, batch {batch}, torch and BLAS threads "
        f"{args.threads}, {args.repeat} interleaved rounds; 1-min load average {load:.1f} on {os.cpu_count()} cores"
    )
    for name, t in times.items():
        fw_t, plain_t = float(np.median(t["fw"])), float(np.median(t["plain"]))
        spread = max(t["fw"]) / min(t["fw"]), max(t["plain"]) / min(t["plain"])
        print(
            f"  {name:36s} median plain {plain_t:8.4f} s, fw {fw_t:8.4f} s; fw / plain: median of the rounds' "
            f"ratios {paired[name]:6.3f}, ratio of the medians {fw_t / plain_t:6.3f} (max/min over rounds: fw "
            f"{spread[0]:.2f}, plain {spread[1]:.2f})"
        )


if __name__ == "__main__":
    main()
