"""The trainable part of a pipeline as one torch module, its LightningModule, batching and history.

Generic over components: it wires whatever modules the encoders, fusion and head build.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from .components import Features

IGNORE = -100


class ComposedModel(nn.Module):
    """Per-stream trainable encoders -> (module fusion) -> head, like TorchMultimodal's LateFusion."""

    def __init__(self, dims: dict[str, int], kinds: dict[str, str], neural: dict[str, list[Any]],
                 fusion: Any, head: Any, n_classes: int, steps: bool):
        super().__init__()
        self.chains = nn.ModuleDict()
        out_dims = {}
        for name, dim in dims.items():
            modules = []
            for enc in neural.get(name, []):
                module = enc.build(dim)
                dim = module.out_dim
                modules.append(module)
            self.chains[name] = nn.ModuleList(modules)
            out_dims[name] = dim
        self.fusion = fusion.build(out_dims) if fusion is not None else None
        head_in = self.fusion.out_dim if self.fusion is not None else next(iter(out_dims.values()))
        self.head = head.build(head_in, n_classes, steps)

    def forward(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> torch.Tensor:
        outs = {}
        for name, chain in self.chains.items():
            x, mask = inputs[name]
            for module in chain:
                x = module(x, mask)
                if x.ndim == 2:
                    mask = None
            outs[name] = (x, mask)
        if self.fusion is not None:
            return self.head(self.fusion({n: x for n, (x, _) in outs.items()}), None)
        ((x, mask),) = outs.values()
        return self.head(x, mask)


class EpisodeData(Dataset):
    def __init__(self, feats: dict[str, list[Features]], targets: list[Any]):
        self.feats, self.targets = feats, targets

    def __len__(self) -> int:
        return len(self.targets)

    def __getitem__(self, i: int) -> tuple[dict[str, Features], Any]:
        return {n: f[i] for n, f in self.feats.items()}, self.targets[i]

    def subset(self, index: np.ndarray) -> "EpisodeData":
        return EpisodeData({n: [f[i] for i in index] for n, f in self.feats.items()}, [self.targets[i] for i in index])


def collate(items: list[tuple[dict[str, Features], Any]]) -> dict[str, Any]:
    inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]] = {}
    lengths = None
    for name in items[0][0]:
        feats = [it[0][name] for it in items]
        if feats[0].kind == "vector":
            inputs[name] = (torch.as_tensor(np.stack([f.values for f in feats]), dtype=torch.float32), None)
            continue
        lens = [len(f.values) for f in feats]
        x = torch.zeros(len(feats), max(lens), feats[0].dim)
        for i, f in enumerate(feats):
            x[i, :lens[i]] = torch.as_tensor(f.values, dtype=torch.float32)
        mask = torch.arange(max(lens))[None, :] < torch.tensor(lens)[:, None]
        inputs[name] = (x, mask)
        lengths = lengths if lengths is not None else torch.tensor(lens)
    targets = [it[1] for it in items]
    if np.ndim(targets[0]) == 0:
        y = torch.tensor(np.array(targets), dtype=torch.long)
    else:
        y = torch.full((len(targets), max(len(t) for t in targets)), IGNORE, dtype=torch.long)
        for i, t in enumerate(targets):
            y[i, :len(t)] = torch.as_tensor(t, dtype=torch.long)
    return {"inputs": inputs, "y": y, "lengths": lengths}


def make_loader(data: EpisodeData, batch_size: int, shuffle: bool = False, seed: int = 0) -> DataLoader:
    generator = torch.Generator().manual_seed(seed) if shuffle else None
    return DataLoader(data, batch_size=batch_size, shuffle=shuffle, collate_fn=collate, generator=generator,
                      num_workers=0)


class LitModule(L.LightningModule):
    """Class-weighted cross-entropy over episodes or (masked) steps, Adam."""

    def __init__(self, model: nn.Module, lr: float, weight_decay: float, class_weights: torch.Tensor | None):
        super().__init__()
        self.model, self.lr, self.weight_decay = model, lr, weight_decay
        self.loss = nn.CrossEntropyLoss(weight=class_weights, ignore_index=IGNORE)

    def _step(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.model(batch["inputs"])
        y = batch["y"]
        flat_logits, flat_y = logits.reshape(-1, logits.shape[-1]), y.reshape(-1)
        loss = self.loss(flat_logits, flat_y)
        keep = flat_y != IGNORE
        acc = (flat_logits.argmax(-1)[keep] == flat_y[keep]).float().mean()
        return loss, acc

    @property
    def _sync(self) -> bool:
        # under DDP every process must see the same epoch metrics, so early stopping agrees; alone, no need
        return self.trainer.world_size > 1

    def training_step(self, batch: dict[str, Any], _: int) -> torch.Tensor:
        loss, acc = self._step(batch)
        n = len(batch["y"])
        self.log("train_loss", loss, on_step=False, on_epoch=True, batch_size=n, sync_dist=self._sync)
        self.log("train_acc", acc, on_step=False, on_epoch=True, batch_size=n, sync_dist=self._sync)
        return loss

    def validation_step(self, batch: dict[str, Any], _: int) -> None:
        loss, acc = self._step(batch)
        n = len(batch["y"])
        self.log("val_loss", loss, on_step=False, on_epoch=True, batch_size=n, prog_bar=True, sync_dist=self._sync)
        self.log("val_acc", acc, on_step=False, on_epoch=True, batch_size=n, sync_dist=self._sync)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)


class History(L.Callback):
    """Per-epoch metrics, early stopping on ``monitor`` and the best weights (restored after fit)."""

    def __init__(self, monitor: str, patience: int, min_delta: float,
                 callbacks: list[Callable[[int, dict[str, float]], None]]):
        self.monitor, self.patience, self.min_delta, self.callbacks = monitor, patience, min_delta, callbacks
        self.rows: list[dict[str, float]] = []
        self.best = float("inf")
        self.best_state: dict[str, torch.Tensor] | None = None
        self.bad_epochs = 0
        self._started = 0.0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._started = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        metrics["epoch_seconds"] = time.perf_counter() - self._started  # training + validation of the epoch
        epoch = trainer.current_epoch
        self.rows.append({"epoch": epoch, **metrics})
        value = metrics.get(self.monitor, float("nan"))
        if value < self.best - self.min_delta:
            self.best, self.bad_epochs = value, 0
            self.best_state = {k: v.detach().clone() for k, v in pl_module.model.state_dict().items()}
        else:
            self.bad_epochs += 1
            if self.patience and self.bad_epochs >= self.patience:
                trainer.should_stop = True
        for callback in self.callbacks:
            callback(epoch, metrics)
