"""The epoch policy: how long a split trains and on what. Early stopping on the validation part when it is large
enough to decide; otherwise an epoch budget from inner cross-validation (then one model on the whole train split,
or the folds' models as an ensemble), or ``train.epochs``.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from .errors import FwError
from .model import Ensemble
from .protocol import inner_folds, validation_split
from .training import EpochCallback, TrainSettings, improves, train_once


class TrainingLines(Protocol):
    """Where training says what it is doing, phase by phase (the runner's plain lines for batch-job logs)."""

    def phase(self, text: str) -> None:
        """One line: a phase starts or ends (``inner fold 2/3: best epoch 14 of 29``)."""

    def epoch(self, phase: str, epoch: int, epochs: int, metrics: dict[str, float]) -> None:
        """An epoch of ``phase`` ended (0-based ``epoch`` of at most ``epochs``); the receiver picks which to show."""


def _quiet_lightning() -> None:
    for name in ("lightning", "lightning.pytorch", "lightning.fabric", "pytorch_lightning"):
        logging.getLogger(name).setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    warnings.filterwarnings("ignore", message=".*treespec.*")
    warnings.filterwarnings("ignore", message=".*no `val_dataloader`.*")


def best_epoch(rows: list[dict[str, float]], monitor: str, min_delta: float = 0.0) -> int:
    """The 1-based epoch ``History`` keeps for ``monitor`` (1 when none has a finite value)."""
    best, at = None, 1
    for k, row in enumerate(rows, 1):
        if improves(row, best, monitor, min_delta):
            best, at = row, k
    return at


def fit_model(
    run: TrainSettings,
    y: np.ndarray,
    groups: list[str] | None,
    n_classes: int,
    callbacks: list[EpochCallback],
    lines: TrainingLines | None = None,
) -> tuple[nn.Module, list[dict[str, float]], int, dict[str, Any]]:
    """Train with the study's ``train`` spec: early stopping on the validation part when it is large enough to
    decide (the weights of its best epoch are kept); otherwise the epoch budget comes from inner cross-validation (or
    is train.epochs) and the model trains on the whole train split, keeping its last weights (with no held-out part
    there is nothing to choose an epoch on: early stopping may still stop on the training loss).
    Returns (model, per-epoch history, processes that trained, notes on the rule).

    ``callbacks`` see one curve per split (with inner cross-validation, the folds' mean, once they are done);
    ``lines`` hears every phase as it happens: each inner fold's epochs and best epoch, then the final training."""
    _quiet_lightning()
    spec, seed = run.spec, run.seed
    stop = spec.early_stopping
    if spec.threads:
        torch.set_num_threads(spec.threads)
    if spec.class_weights == "balanced":
        counts = np.bincount(y, minlength=n_classes).astype(float)
        run = replace(
            run,
            weights=torch.tensor(
                np.where(counts > 0, counts.sum() / (len(counts) * np.maximum(counts, 1)), 0.0), dtype=torch.float32
            ),
        )
    tr, va = validation_split(y, groups, spec.val_fraction, seed)
    small = 0 < len(va) < stop.min_val_episodes and stop.patience > 0
    by = "" if stop.monitor == "val_loss" else f" by {stop.monitor}"  # said in the epochs rule

    def shown(phase: str) -> list[EpochCallback]:
        return [lambda e, m: lines.epoch(phase, e, spec.epochs, m)] if lines else []

    if not small:
        deciding = len(va) > 0 and stop.patience > 0  # patience 0: no stopping, the last weights
        model, history, world = train_once(
            run, tr, va, spec.epochs, stop.patience, [*callbacks, *shown("training")], keep_best=deciding
        )
        unused = (
            f" (train.early_stopping.final ensemble unused: the validation part of {len(va)} >= "
            f"{stop.min_val_episodes} episodes decides)"
            if stop.final == "ensemble" and deciding
            else ""
        )
        rule = (
            f"early stopping on {len(va)} validation episodes{by}{unused}"
            if deciding
            else f"early stopping off (patience 0): {len(history)} epochs, the last weights"
            if stop.patience == 0
            else "no validation part"
            + (
                f" (train.early_stopping.monitor {stop.monitor} unused: the training loss decides when to stop)"
                if stop.monitor != "val_loss"
                else ""
            )
        )
        return model, history, world, {"epochs_rule": rule, "epochs_trained": len(history)}
    everything = np.arange(len(y))
    why = f"validation part of {len(va)} < {stop.min_val_episodes} episodes"
    curve: list[dict[str, float]] = []
    if stop.small == "inner-cv":
        if spec.strategy.startswith(("ddp_spawn", "ddp_fork", "ddp_notebook")):
            raise FwError(
                f"inner cross-validation ({why}) reads each fold's epochs, which processes started by "
                f"train.strategy {spec.strategy} do not hand back: use strategy ddp or auto, a larger "
                "val_fraction, or early_stopping.small: fixed"
            )
        folds = inner_folds(y, groups, stop.inner_folds, seed)
        # each fold trains on the rest and stops `patience` epochs after its best epoch on its held-out part
        ensemble = stop.final == "ensemble"
        runs, best, models = [], [], []
        for k, (a, b) in enumerate(folds, 1):
            phase = f"inner fold {k}/{len(folds)}"
            if lines:
                lines.phase(f"{phase}: training on {len(a)} episodes, watching {len(b)} ({why})")
            fold_model, rows, world = train_once(
                run, a, b, spec.epochs, stop.patience, shown(phase), keep_best=ensemble
            )
            runs.append(rows)
            if ensemble:
                models.append(fold_model)
            best.append(best_epoch(rows, stop.monitor, stop.min_delta))
            if lines:
                lines.phase(
                    f"{phase}: best epoch {best[-1]} of {len(rows)} "
                    f"({stop.monitor} {rows[best[-1] - 1].get(stop.monitor, np.nan):.4f})"
                )
        epochs = int(np.median(best))
        for epoch in range(max(len(r) for r in runs)):
            row: dict[str, float] = {"epoch": epoch}
            for key in ("train_loss", "val_loss", "train_acc", "val_acc", *(("epoch_seconds",) if ensemble else ())):
                values = [r[epoch][key] for r in runs if len(r) > epoch and key in r[epoch]]
                if values:
                    row[key] = float(np.mean(values))
            curve.append(row)
        rule = (
            f"inner-cv: {len(folds)} folds of the {len(y)} train episodes chose {epochs} epochs (the median "
            f"of the folds' best epochs{by} {', '.join(map(str, best))}); {why}"
        )
        for row in curve:  # the pruner and progress lines see the inner folds' mean validation curve
            for callback in callbacks:
                callback(int(row["epoch"]), {k: v for k, v in row.items() if k not in ("epoch", "epoch_seconds")})
        if ensemble:  # the folds' models at their best epochs answer together; nothing is trained again
            rule = (
                f"inner-cv ensemble: the {len(folds)} folds' models of the {len(y)} train episodes, each at its "
                f"best epoch{by} ({', '.join(map(str, best))}), average their probabilities; {why}"
            )
            if lines:
                lines.phase(rule)
            return (
                Ensemble(models, sigmoid=run.multi_label == "sigmoid"),
                curve,
                world,
                {"epochs_rule": rule, "epochs_trained": ", ".join(map(str, best))},
            )
    else:
        epochs = spec.epochs
        rule = f"fixed: {epochs} epochs on all {len(y)} train episodes; {why}"
    if lines:
        lines.phase(f"final training: {rule}")
    final = [lambda e, m: lines.epoch("final training", e, epochs, m)] if lines else []
    model, history, world = train_once(
        run, everything, everything[:0], epochs, 0, [*([] if curve else callbacks), *final], keep_best=False
    )
    for row, inner in zip(history, curve):  # the learning curve: final training + the inner folds' validation
        row.update({k: v for k, v in inner.items() if k.startswith("val_")})
    return model, history, world, {"epochs_rule": rule, "epochs_trained": epochs}
