"""Training one model: the LightningModule (class-weighted loss, Adam), early stopping with the per-epoch history,
and the loop that drives them (``train_once``). How long a split trains, and on which episodes, is ``epochs.py``;
the model itself ``model.py``; its batches ``batches.py``.

On one CPU process (the default ``train:``: accelerator cpu, strategy auto, 1 device, 1 node) the same
LightningModule is driven by a lean loop (``_lean_fit``) instead of a ``Trainer``: the steps Lightning takes
for it — seeded loaders, closure step with zero_grad, backward, gradient clipping, Adam, epoch means weighted by
batch size, validation under inference mode, the History callback — without Lightning's per-fit set-up and
per-step hooks, which on small data sets cost more than the training itself (``bench/pipeline_overhead.py``).
The weights and metrics are the same as through a ``Trainer`` (``tests/test_training.py``). Every other set-up
(GPUs, DDP, several nodes) goes through Lightning.

What the lean loop saves per step, measured against a hand-written loop (``bench/pipeline_overhead.py``): a set
whose episodes share one length is stacked once and a batch is rows of it (``EpisodeData``), taken without the
DataLoader iterator (``_batches``, the same order and random numbers); the training accuracy is one comparison
per epoch (``LitModule.epoch_accuracy``); the best weights are copied into the same tensors; and where there is
no GPU the optimizer's per-step CUDA check does not load NVML (``runtime_cuda_check``).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.utils.data import BatchSampler, DataLoader, RandomSampler, SequentialSampler

from .batches import IGNORE, EpisodeData, make_loader
from .contract import Features
from .errors import FwError


class LitModule(L.LightningModule):
    """Class-weighted cross-entropy over episodes or (masked) steps, Adam."""

    def __init__(
        self,
        model: nn.Module,
        lr: float,
        weight_decay: float,
        class_weights: torch.Tensor | None,
        multi_label: str | None = None,
        stream_loss: float = 0.0,
    ):
        super().__init__()
        self.model, self.lr, self.weight_decay = model, lr, weight_decay
        self.stream_loss = stream_loss
        self.multi_label = multi_label
        # class sets (multi_label): one sigmoid per class (binary cross-entropy), or soft targets of one softmax
        self.loss = (
            nn.BCEWithLogitsLoss()
            if multi_label == "sigmoid"
            else nn.CrossEntropyLoss(weight=class_weights, ignore_index=IGNORE)
        )

    def _of(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        if y.dtype == torch.float32 or y.ndim == 1:  # class sets, or one class per episode (nothing ignored)
            return self.loss(logits, y)
        return self.loss(logits.reshape(-1, logits.shape[-1]), y.reshape(-1))

    def _loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(loss, logits, targets) of a batch: the fused head's (what is logged, validated and early-stopped on)."""
        logits, y = self.model(batch["inputs"]), batch["y"]
        return self._of(logits, y), logits, y

    def _objective(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(what training minimises, the fused loss, logits, targets): with ``stream_loss`` the fused loss plus that
        times the mean of the stream heads' losses, else the fused loss."""
        if self.stream_loss <= 0:
            loss, logits, y = self._loss(batch)
            return loss, loss, logits, y
        (logits, streams), y = self.model.forward_streams(batch["inputs"]), batch["y"]
        loss = self._of(logits, y)
        extra = torch.stack([self._of(s, y) for s in streams.values()]).mean()
        return loss + self.stream_loss * extra, loss, logits, y

    def _accuracy(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Class sets: the whole set right (sigmoid) / the top class (scores); else the share of (unignored)
        episodes or steps whose top class is right."""
        if y.dtype == torch.float32:
            if self.multi_label == "sigmoid":
                return ((logits > 0) == (y > 0.5)).all(dim=1).float().mean()
            return (logits.argmax(-1) == y.argmax(-1)).float().mean()
        if y.ndim == 1:
            return (logits.argmax(-1) == y).float().mean()
        flat_logits, flat_y = logits.reshape(-1, logits.shape[-1]), y.reshape(-1)
        keep = flat_y != IGNORE
        return (flat_logits.argmax(-1)[keep] == flat_y[keep]).float().mean()

    def _step(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        loss, logits, y = self._loss(batch)
        return loss, self._accuracy(logits, y)

    def epoch_accuracy(self, kept: list[tuple[torch.Tensor, torch.Tensor]]) -> "_EpochMean":
        """The epoch mean of the batches' accuracies (``kept``: each batch's detached logits and targets), as
        Lightning reduces one logged per batch. One class per episode: every batch's share of hits from one
        comparison over the epoch (the float32 of hits / n, what ``_accuracy``'s mean gives); else batch by batch."""
        mean = _EpochMean()
        if kept and all(y.dtype == torch.long and y.ndim == 1 for _, y in kept):
            hits = (torch.cat([lg for lg, _ in kept]).argmax(-1) == torch.cat([y for _, y in kept])).numpy()
            sizes = [len(y) for _, y in kept]
            for c, n in zip(np.add.reduceat(hits.astype(np.int64), np.cumsum([0, *sizes[:-1]])), sizes):
                mean.add(np.float32(int(c) / n), n)
            return mean
        for logits, y in kept:
            mean.add(self._accuracy(logits, y), len(y))
        return mean

    @property
    def _sync(self) -> bool:
        # under DDP every process must see the same epoch metrics, so early stopping agrees; alone, no need
        return self.trainer.world_size > 1

    def training_step(self, batch: dict[str, Any], _: int) -> torch.Tensor:
        objective, loss, logits, y = self._objective(batch)
        n = len(batch["y"])
        self.log("train_loss", loss, on_step=False, on_epoch=True, batch_size=n, sync_dist=self._sync)
        self.log(
            "train_acc", self._accuracy(logits, y), on_step=False, on_epoch=True, batch_size=n, sync_dist=self._sync
        )
        return objective

    def validation_step(self, batch: dict[str, Any], _: int) -> None:
        loss, acc = self._step(batch)
        n = len(batch["y"])
        self.log("val_loss", loss, on_step=False, on_epoch=True, batch_size=n, prog_bar=True, sync_dist=self._sync)
        self.log("val_acc", acc, on_step=False, on_epoch=True, batch_size=n, sync_dist=self._sync)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)


def improves(row: dict[str, float], best: dict[str, float] | None, monitor: str, min_delta: float) -> bool:
    """Whether an epoch's ``row`` beats the best so far on ``monitor``: a loss by falling more than ``min_delta``; an
    accuracy by rising more than ``min_delta``, or by staying the same with less validation loss (accuracy on a few
    dozen episodes ties often: an epoch that learned nothing must not win a tie). A value that is not finite never
    improves."""
    value = row.get(monitor, float("nan"))
    if not np.isfinite(value):
        return False
    if best is None:
        return True
    if not monitor.endswith("_acc"):
        return value < best[monitor] - min_delta
    if value > best[monitor] + min_delta:
        return True
    loss, best_loss = row.get("val_loss", float("nan")), best.get("val_loss", float("nan"))
    return (
        bool(np.isclose(value, best[monitor], rtol=1e-6, atol=1e-9))
        and np.isfinite(loss)
        and (not np.isfinite(best_loss) or loss < best_loss)
    )


class History(L.Callback):
    """Per-epoch metrics, early stopping on ``monitor`` (a loss: least is best; an accuracy: most is best, a tie to
    the less validation loss; see ``improves``) and, with ``keep_best``, the best weights (restored after fit)."""

    def __init__(
        self,
        monitor: str,
        patience: int,
        min_delta: float,
        callbacks: list[Callable[[int, dict[str, float]], None]],
        keep_best: bool = True,
    ):
        self.monitor, self.patience, self.min_delta, self.callbacks = monitor, patience, min_delta, callbacks
        self.keep_best = keep_best
        self.rows: list[dict[str, float]] = []
        self.best: dict[str, float] | None = None  # the best epoch's metrics
        self.best_state: dict[str, torch.Tensor] | None = None
        self.bad_epochs = 0
        self._started = 0.0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._started = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        metrics["epoch_seconds"] = time.perf_counter() - self._started  # training + validation of the epoch
        epoch = trainer.current_epoch
        if not np.isfinite(metrics.get("train_loss", 0.0)):  # every later epoch and the model would be NaN too
            raise FwError(
                f"training diverged: the training loss of epoch {epoch + 1} is {metrics['train_loss']} (the "
                "features entering the model were finite); lower train.lr, set train.gradient_clip, or "
                "look at the trainable encoders and the head"
            )
        self.rows.append({"epoch": epoch, **metrics})
        if improves(metrics, self.best, self.monitor, self.min_delta):
            self.best, self.bad_epochs = metrics, 0
            if self.keep_best:  # copied into the same tensors each time (a fresh clone per epoch costs more)
                state = pl_module.model.state_dict()
                if (
                    self.best_state is None
                    or self.best_state.keys() != state.keys()
                    or any(self.best_state[k].shape != v.shape for k, v in state.items())
                ):
                    self.best_state = {k: v.detach().clone() for k, v in state.items()}
                else:
                    for k, v in state.items():
                        self.best_state[k].copy_(v)
        else:
            self.bad_epochs += 1
            if self.patience and self.bad_epochs >= self.patience:
                trainer.should_stop = True
        for callback in self.callbacks:
            callback(epoch, metrics)


EpochCallback = Callable[[int, dict[str, float]], None]


def lean(spec: Any) -> bool:
    """Whether the lean loop trains: one CPU process, as Lightning would run it with this ``train:`` spec."""
    one = spec.devices in (1, "1", "1,") and spec.num_nodes == 1 and spec.strategy in ("auto", "single_device")
    if spec.accelerator == "auto":
        cpu = not torch.cuda.is_available() and not torch.backends.mps.is_available()
    else:
        cpu = spec.accelerator == "cpu"
    return one and cpu


class _LeanTrainer:
    """What ``History`` reads from a trainer, for the lean loop."""

    def __init__(self) -> None:
        self.callback_metrics: dict[str, float] = {}
        self.current_epoch = 0
        self.should_stop = False


class _EpochMean:
    """An epoch metric as Lightning reduces ``self.log(..., on_epoch=True, batch_size=n)``: float32 sum of
    value x n over the batches, divided by the summed n (the same float32 arithmetic, on numpy scalars)."""

    def __init__(self) -> None:
        self.total = np.float32(0.0)
        self.count = 0

    def add(self, value: torch.Tensor | np.float32, n: int) -> None:
        self.total = self.total + np.float32(value.item() if isinstance(value, torch.Tensor) else value) * np.float32(n)
        self.count += n

    def value(self) -> float:
        return float(self.total / np.float32(self.count))


def _batches(loader: DataLoader) -> Iterator[dict[str, Any]]:
    """One epoch of the loader's batches, without the DataLoader iterator's per-batch machinery: a stacked
    EpisodeData's straight from its tensors, in the order the loader's sampler gives. The random numbers are
    drawn as iterating the loader draws them (torch 2.x: the iterator's base seed, then RandomSampler's
    permutation and its second, empty-remainder one), so every epoch's order and every later random number are
    the same as through the loader; ``tests/test_training.py`` checks it against the loader, epoch by epoch."""
    data, sampler = loader.dataset, getattr(loader.batch_sampler, "sampler", None)
    plain = (
        isinstance(data, EpisodeData)
        and not loader.num_workers
        and data.stacked()
        and type(loader.batch_sampler) is BatchSampler
        and not loader.batch_sampler.drop_last
    )
    shuffled = (
        type(sampler) is RandomSampler
        and not sampler.replacement
        and sampler.num_samples == len(data)
        and sampler.generator is not None
    )
    if not plain or not (shuffled or type(sampler) is SequentialSampler):
        yield from loader
        return
    torch.empty((), dtype=torch.int64).random_(generator=loader.generator)  # the iterator's base seed
    if shuffled:
        order = torch.randperm(len(data), generator=sampler.generator)
        torch.randperm(len(data), generator=sampler.generator)  # the sampler's remainder permutation (of 0 kept)
    else:
        order = torch.arange(len(data))
    for rows in order.split(loader.batch_sampler.batch_size):
        yield data.rows(rows)


NVML_CHECK = "PYTORCH_NVML_BASED_CUDA_CHECK"


@contextmanager
def runtime_cuda_check() -> Iterator[None]:
    """Lightning sets PYTORCH_NVML_BASED_CUDA_CHECK=1 when imported, so that asking whether CUDA is there does not
    initialise it (and forks stay usable). torch's ``Optimizer.step`` asks at every step, and through NVML that is a
    library load each time: 0.07-0.18 ms a step on this machine, up to a seventh of a small LSTM's step. Where there
    is no GPU (torch counts none) there is nothing to keep uninitialised: inside this block the check is the CUDA
    runtime's (counted once, then cached by torch); the setting is restored after."""
    if os.environ.get(NVML_CHECK) != "1" or torch.cuda.device_count() > 0:
        yield
        return
    os.environ.pop(NVML_CHECK, None)  # (pop: another block may have taken it already)
    try:
        yield
    finally:
        os.environ[NVML_CHECK] = "1"


def _lean_fit(
    lit: LitModule, history: History, train_loader: DataLoader, val_loader: DataLoader | None, epochs: int, spec: Any
) -> None:
    """Lightning's fit loop for one CPU process, without its machinery (see the module's docstring)."""
    torch.use_deterministic_algorithms(True)  # as Trainer(deterministic=True): the setting stays on after fit
    trainer = _LeanTrainer()
    optimizer = lit.configure_optimizers()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    bar = None
    if spec.progress and sys.stderr.isatty():
        from tqdm.auto import tqdm

        bar = tqdm(total=epochs, desc="epochs", leave=False, dynamic_ncols=True)
    lit.train()  # (and again after each validation)
    try:
        for epoch in range(epochs):
            trainer.current_epoch = epoch
            history.on_train_epoch_start(trainer, lit)  # type: ignore[arg-type]  # the lean loop's stand-in Trainer
            loss_mean, kept = _EpochMean(), []
            for batch in _batches(train_loader):

                def closure(batch: dict[str, Any] = batch) -> torch.Tensor:
                    objective, loss, logits, y = lit._objective(batch)
                    loss_mean.add(loss, y.shape[0])
                    kept.append((logits.detach(), y))  # the accuracies: once, at the epoch's end
                    optimizer.zero_grad()
                    objective.backward()
                    if spec.gradient_clip:
                        torch.nn.utils.clip_grad_norm_(params, spec.gradient_clip)
                    return objective

                optimizer.step(closure)
            metrics = {"train_loss": loss_mean.value(), "train_acc": lit.epoch_accuracy(kept).value()}
            if val_loader is not None:
                lit.eval()
                val_loss, val_acc = _EpochMean(), _EpochMean()
                with torch.inference_mode():
                    for batch in _batches(val_loader):
                        loss, acc = lit._step(batch)
                        val_loss.add(loss, len(batch["y"]))
                        val_acc.add(acc, len(batch["y"]))
                lit.train()
                metrics.update(val_loss=val_loss.value(), val_acc=val_acc.value())
            trainer.callback_metrics = metrics
            history.on_train_epoch_end(trainer, lit)  # type: ignore[arg-type]  # the lean loop's stand-in Trainer
            if bar is not None:
                bar.set_postfix({k: f"{float(v):.3f}" for k, v in metrics.items()}, refresh=False)
                bar.update()
            if trainer.should_stop:
                break
    finally:
        if bar is not None:
            bar.close()


@dataclass(frozen=True)
class TrainSettings:
    """What every training of one split shares (each inner fold's and the final one): how to build a fresh model,
    the study's ``train:`` spec, the seed, the features, the targets, the loss's class weights and the multi-label
    mode."""

    build: Callable[[], nn.Module]
    spec: Any  # the study's train: block (study.TrainSpec)
    seed: int
    feats: dict[str, list[Features]]
    targets: list[Any]  # one per episode: its class index, its per-step class indices, or its class-set row
    weights: torch.Tensor | None = None  # per class, for the cross-entropy (train.class_weights)
    multi_label: str | None = None  # "sigmoid" or "scores" (study.multi_label.mode), else one class per episode


def train_once(
    run: TrainSettings,
    tr: np.ndarray,
    va: np.ndarray,
    epochs: int,
    patience: int,
    callbacks: list[EpochCallback],
    keep_best: bool,
) -> tuple[nn.Module, list[dict[str, float]], int]:
    """A fresh model (seeded, from ``run.build``) trained on ``tr`` for up to ``epochs``, watching ``va`` when it is not
    empty; with ``keep_best`` the weights of the best epoch are restored. Returns (model, history, world size)."""
    spec, seed = run.spec, run.seed
    L.seed_everything(seed, workers=True, verbose=False)
    model = run.build()
    data = EpisodeData(run.feats, run.targets)
    train_loader = make_loader(data.subset(tr), spec.batch_size, shuffle=True, seed=seed)
    val_loader = make_loader(data.subset(va), spec.batch_size) if len(va) else None
    lit = LitModule(model, spec.lr, spec.weight_decay, run.weights, run.multi_label, spec.stream_loss)
    history = History(
        monitor=spec.early_stopping.monitor if val_loader else "train_loss",
        patience=patience,
        min_delta=spec.early_stopping.min_delta,
        callbacks=callbacks,
        keep_best=keep_best,
    )
    if lean(spec):
        with runtime_cuda_check():
            _lean_fit(lit, history, train_loader, val_loader, epochs, spec)
        if keep_best and history.best_state is not None:
            model.load_state_dict(history.best_state)
        return model, history.rows, 1
    trainer = L.Trainer(
        max_epochs=epochs,
        accelerator=spec.accelerator,
        devices=spec.devices,
        strategy=spec.strategy,
        num_nodes=spec.num_nodes,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=spec.progress and sys.stderr.isatty(),
        deterministic=True,
        gradient_clip_val=spec.gradient_clip,
        callbacks=[history],
        num_sanity_val_steps=0,
    )
    try:
        trainer.fit(lit, train_loader, val_loader)
    except SystemExit:
        if trainer.interrupted:  # Lightning turns Ctrl-C into exit(1) and ignores SIGINT from then on
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt from None
        raise
    if keep_best and history.best_state is not None:
        model.load_state_dict(history.best_state)
    return model, history.rows, trainer.world_size
