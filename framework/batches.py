"""Batches of episodes' features for the torch model: the data set, its loaders, and the target tensors.

A set whose episodes share one length is stacked once and a batch is rows of it (``EpisodeData``); otherwise
``collate`` builds each batch from the episodes, padding sequences and masking what was padded.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from .contract import Features

IGNORE = -100  # a per-step target that is padding: the loss ignores it


STACK_LIMIT = 256 * 2**20  # bytes: a set up to this size is stacked once; a larger one is collated per batch


class EpisodeData(Dataset):
    """Episodes' features and targets. The DataLoader takes whole batches from ``__getitems__``: when every
    stream's episodes have one length (and the set fits ``STACK_LIMIT``) the streams and targets are stacked once,
    at the first batch, and a batch is rows of those tensors; otherwise ``collate`` builds it from the episodes.
    Either way the batch holds the same tensors (a boolean mask, True everywhere, for sequences)."""

    def __init__(self, feats: dict[str, list[Features]], targets: list[Any]):
        self.feats, self.targets = feats, targets
        self._stacked: dict[str, Any] | None = None

    def __len__(self) -> int:
        return len(self.targets)

    def __getitem__(self, i: int) -> tuple[dict[str, Features], Any]:
        return {n: f[i] for n, f in self.feats.items()}, self.targets[i]

    def __getitems__(self, index: list[int]) -> dict[str, Any]:
        if not self.stacked():
            return collate([self[i] for i in index])
        return self.rows(torch.as_tensor(index, dtype=torch.long))

    def stacked(self) -> bool:
        """Whether batches are rows of tensors stacked once (see the class)."""
        if self._stacked is None:
            self._stacked = _stack(self.feats, self.targets)
        return bool(self._stacked)

    def rows(self, rows: torch.Tensor) -> dict[str, Any]:
        """The batch of episodes ``rows`` (a 1-D index tensor) of a stacked set."""
        n = len(rows)
        inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]] = {}
        lengths = None
        for name, x, vector in self._stacked["inputs"]:
            if vector:
                inputs[name] = (x.index_select(0, rows), None)
                continue
            inputs[name] = (x.index_select(0, rows), torch.ones(n, x.shape[1], dtype=torch.bool))
            lengths = lengths if lengths is not None else torch.full((n,), x.shape[1], dtype=torch.long)
        return {"inputs": inputs, "y": self._stacked["y"].index_select(0, rows), "lengths": lengths}

    def subset(self, index: np.ndarray) -> "EpisodeData":
        return EpisodeData({n: [f[i] for i in index] for n, f in self.feats.items()}, [self.targets[i] for i in index])


def _stack(feats: dict[str, list[Features]], targets: list[Any]) -> dict[str, Any]:
    """Every stream as one float32 tensor (N x D, or N x T x D when its episodes share T; with its name and whether it
    is a vector) and the targets as one,
    as ``collate`` converts them; empty when some stream or the per-step targets vary in length, or the set is
    larger than ``STACK_LIMIT``."""
    if not targets:
        return {}
    size = 0
    for items in feats.values():
        if len({np.shape(f.values) for f in items}) != 1:
            return {}
        size += len(items) * int(np.prod(np.shape(items[0].values))) * 4
    if size > STACK_LIMIT:
        return {}
    if np.ndim(targets[0]) == 1 and not _class_sets(targets) and len({len(t) for t in targets}) != 1:
        return {}  # per-step targets of several lengths: padded per batch, by collate
    y = target_tensor(targets)
    inputs = []
    for name, items in feats.items():
        x = np.empty((len(items), *np.shape(items[0].values)), dtype=np.float32)  # no float64 copy on the way
        for i, f in enumerate(items):
            x[i] = f.values
        inputs.append((name, torch.from_numpy(x), items[0].kind == "vector"))
    return {"inputs": inputs, "y": y}


def collate(items: list[tuple[dict[str, Features], Any]]) -> dict[str, Any]:
    inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]] = {}
    lengths = None
    for name in items[0][0]:
        feats = [it[0][name] for it in items]
        if feats[0].kind == "vector":
            inputs[name] = (torch.as_tensor(np.stack([f.values for f in feats]), dtype=torch.float32), None)
            continue
        lens = [len(f.values) for f in feats]
        if min(lens) == max(lens):  # one length (fixed-length recordings): one copy, no padding
            x = torch.as_tensor(np.stack([f.values for f in feats]), dtype=torch.float32)
        else:
            x = torch.zeros(len(feats), max(lens), feats[0].dim)
            for i, f in enumerate(feats):
                x[i, : lens[i]] = torch.as_tensor(f.values, dtype=torch.float32)
        mask = torch.arange(max(lens))[None, :] < torch.tensor(lens)[:, None]
        inputs[name] = (x, mask)
        lengths = lengths if lengths is not None else torch.tensor(lens)
    return {"inputs": inputs, "y": target_tensor([it[1] for it in items]), "lengths": lengths}


def _class_sets(targets: list[Any]) -> bool:
    return np.ndim(targets[0]) == 1 and np.asarray(targets[0]).dtype.kind == "f"


def target_tensor(targets: list[Any]) -> torch.Tensor:
    """Episodes' targets as one tensor: class sets (float rows) as float32, one class per episode as long, per-step
    classes as long rows padded with IGNORE to the longest."""
    if _class_sets(targets):
        return torch.as_tensor(np.stack(targets), dtype=torch.float32)
    if np.ndim(targets[0]) == 0:
        return torch.tensor(np.array(targets), dtype=torch.long)
    y = torch.full((len(targets), max(len(t) for t in targets)), IGNORE, dtype=torch.long)
    for i, t in enumerate(targets):
        y[i, : len(t)] = torch.as_tensor(t, dtype=torch.long)
    return y


def make_loader(data: EpisodeData, batch_size: int, shuffle: bool = False, seed: int = 0) -> DataLoader:
    generator = torch.Generator().manual_seed(seed) if shuffle else None
    return DataLoader(
        data, batch_size=batch_size, shuffle=shuffle, collate_fn=_batch, generator=generator, num_workers=0
    )


def _batch(batch: dict[str, Any]) -> dict[str, Any]:
    """The loader's collate: EpisodeData.__getitems__ already made the batch."""
    return batch
