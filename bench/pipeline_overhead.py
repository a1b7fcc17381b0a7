"""How much does fw's pipeline cost over a hand-written PyTorch loop?

Trains the same 2 x 128 LSTM on the same standardised UCI LP1 sequences for the same number
of epochs and batches, once through fw (Pipeline: fit encoders, Lightning Trainer, history,
early-stopping bookkeeping) and once with a plain loop, and prints the wall-time ratio
fw / plain measured in this run. Usage: python bench/pipeline_overhead.py [--epochs 30] [--repeat 3]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fw.framework.compose import compose
from fw.framework.pipeline import Pipeline
from fw.framework.study import load_study

ROOT = Path(__file__).resolve().parents[1]


def plain_loop(x: np.ndarray, y: np.ndarray, epochs: int, batch: int, seed: int) -> float:
    torch.manual_seed(seed)
    lstm = nn.LSTM(x.shape[-1], 128, num_layers=2, batch_first=True)
    out = nn.Linear(128, int(y.max()) + 1)
    opt = torch.optim.Adam([*lstm.parameters(), *out.parameters()], lr=1e-3)
    xt, yt = torch.tensor(x, dtype=torch.float32), torch.tensor(y)
    gen = torch.Generator().manual_seed(seed)
    start = time.perf_counter()
    for _ in range(epochs):
        for idx in torch.randperm(len(xt), generator=gen).split(batch):
            h, _ = lstm(xt[idx])
            loss = nn.functional.cross_entropy(out(h[:, -1]), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    study = load_study(ROOT / "studies" / "uci_lp1_lstm.yaml",
                       [f"train.epochs={args.epochs}", "train.val_fraction=0", "train.early_stopping.patience=0",
                        "train.progress=false"])
    plan = compose(study)
    data = plan.dataset.make().open(study.base_dir)
    episodes = data.episodes
    fw_times, plain_times = [], []
    for r in range(args.repeat):
        pipe = Pipeline(plan, data.classes, data.safe_class, seed=r)
        start = time.perf_counter()
        pipe.fit(episodes)
        fw_times.append(time.perf_counter() - start)
        feats = pipe.features(episodes)["wrench"]
        x = np.stack([f.values for f in feats])
        y = np.array([data.classes.index(e.label) for e in episodes])
        plain_times.append(plain_loop(x, y, args.epochs, study.train.batch_size, r))
    fw_t, plain_t = float(np.median(fw_times)), float(np.median(plain_times))
    print(f"LSTM 2x128 on UCI LP1 ({len(episodes)} episodes), {args.epochs} epochs, median of {args.repeat}:")
    print(f"  plain PyTorch loop : {plain_t:7.3f} s")
    print(f"  fw Pipeline.fit    : {fw_t:7.3f} s")
    print(f"  ratio fw / plain   : {fw_t / plain_t:7.2f}")


if __name__ == "__main__":
    main()
