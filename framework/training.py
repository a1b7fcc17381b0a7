"""Training: the trainable part of a pipeline as one torch module, its LightningModule, batching,
early stopping with the per-epoch history, and the Lightning ``Trainer`` set-up (``fit_model``).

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

Generic over components: it wires whatever modules the encoders, fusion and head build.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import time
import warnings
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Protocol

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.utils.data import BatchSampler, DataLoader, Dataset, RandomSampler, SequentialSampler

from .contract import Features
from .errors import FwError
from .protocol import validation_split

IGNORE = -100


class ComposedModel(nn.Module):
    """Per-stream trainable encoders -> (module fusion) -> head, like TorchMultimodal's LateFusion."""

    def __init__(self, dims: dict[str, int], kinds: dict[str, str], neural: dict[str, list[Any]],
                 fusion: Any, head: Any, n_classes: int, steps: bool, stream_heads: bool = False):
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
        # train.stream_loss: a linear classifier on each stream's vector, trained beside the head, never answering
        self.stream_heads = nn.ModuleDict({n: nn.Linear(d, n_classes) for n, d in out_dims.items()}) \
            if stream_heads else None

    def forward(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> torch.Tensor:
        return self.head(*self.head_input(inputs))

    def forward_streams(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]
                        ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The head's logits and, with stream heads, each stream's own classifier's logits (one pass)."""
        outs = self.stream_outputs(inputs)
        logits = self.head(*self.fused(outs))
        if self.stream_heads is None:
            return logits, {}
        return logits, {n: self.stream_heads[n](x) for n, (x, _) in outs.items()}

    def head_input(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What the head reads: the fused features (x, mask)."""
        return self.fused(self.stream_outputs(inputs))

    def fused(self, outs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.fusion is not None:
            return self.fusion({n: x for n, (x, _) in outs.items()}), None
        ((x, mask),) = outs.values()
        return x, mask

    def stream_outputs(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]
                       ) -> dict[str, tuple[torch.Tensor, torch.Tensor | None]]:
        """Each stream's chain's output (x, mask)."""
        outs = {}
        for name, chain in self.chains.items():
            x, mask = inputs[name]
            for module in chain:
                x = module(x, mask)
                if x.ndim == 2:
                    mask = None
            outs[name] = (x, mask)
        return outs


class Ensemble(nn.Module):
    """Several trained models of one composition answering as one (``train.early_stopping.final: ensemble``): the
    mean of their probabilities, returned as logits (``combine``), so that everything reading a model's logits reads
    the ensemble's."""

    def __init__(self, members: list[nn.Module], sigmoid: bool = False):
        super().__init__()
        self.members = nn.ModuleList(members)
        self.sigmoid = sigmoid

    def forward(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> torch.Tensor:
        return combine(torch.stack([m(inputs) for m in self.members]), self.sigmoid)


def combine(outs: torch.Tensor, sigmoid: bool) -> torch.Tensor:
    """Members' logits (M x ...) -> the ensemble's: the log of the mean softmax plus the members' mean logsumexp (the
    same probabilities; an energy score reads the members' mean energy), or with ``sigmoid`` the logit of each
    class' mean probability."""
    if sigmoid:
        return torch.logit(torch.sigmoid(outs).mean(0), eps=1e-6)
    return torch.log(torch.softmax(outs, dim=-1).mean(0).clamp_min(1e-12)) + \
        torch.logsumexp(outs, dim=-1, keepdim=True).mean(0)


def members(model: nn.Module) -> list[nn.Module]:
    """The ComposedModels a trained model is: an ensemble's members, else the model itself."""
    return list(model.members) if isinstance(model, Ensemble) else [model]


STACK_LIMIT = 256 * 2 ** 20  # bytes: a set up to this size is stacked once; a larger one is collated per batch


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
                x[i, :lens[i]] = torch.as_tensor(f.values, dtype=torch.float32)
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
        y[i, :len(t)] = torch.as_tensor(t, dtype=torch.long)
    return y


def make_loader(data: EpisodeData, batch_size: int, shuffle: bool = False, seed: int = 0) -> DataLoader:
    generator = torch.Generator().manual_seed(seed) if shuffle else None
    return DataLoader(data, batch_size=batch_size, shuffle=shuffle, collate_fn=_batch, generator=generator,
                      num_workers=0)


def _batch(batch: dict[str, Any]) -> dict[str, Any]:
    """The loader's collate: EpisodeData.__getitems__ already made the batch."""
    return batch


class LitModule(L.LightningModule):
    """Class-weighted cross-entropy over episodes or (masked) steps, Adam."""

    def __init__(self, model: nn.Module, lr: float, weight_decay: float, class_weights: torch.Tensor | None,
                 multi_label: str | None = None, stream_loss: float = 0.0):
        super().__init__()
        self.model, self.lr, self.weight_decay = model, lr, weight_decay
        self.stream_loss = stream_loss
        self.multi_label = multi_label
        # class sets (multi_label): one sigmoid per class (binary cross-entropy), or soft targets of one softmax
        self.loss = nn.BCEWithLogitsLoss() if multi_label == "sigmoid" else \
            nn.CrossEntropyLoss(weight=class_weights, ignore_index=IGNORE)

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
        self.log("train_acc", self._accuracy(logits, y), on_step=False, on_epoch=True, batch_size=n,
                 sync_dist=self._sync)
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
    return bool(np.isclose(value, best[monitor], rtol=1e-6, atol=1e-9)) and np.isfinite(loss) and \
        (not np.isfinite(best_loss) or loss < best_loss)


class History(L.Callback):
    """Per-epoch metrics, early stopping on ``monitor`` (a loss: least is best; an accuracy: most is best, a tie to
    the less validation loss; see ``improves``) and, with ``keep_best``, the best weights (restored after fit)."""

    def __init__(self, monitor: str, patience: int, min_delta: float,
                 callbacks: list[Callable[[int, dict[str, float]], None]], keep_best: bool = True):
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
        self.rows.append({"epoch": epoch, **metrics})
        if improves(metrics, self.best, self.monitor, self.min_delta):
            self.best, self.bad_epochs = metrics, 0
            if self.keep_best:  # copied into the same tensors each time (a fresh clone per epoch costs more)
                state = pl_module.model.state_dict()
                if self.best_state is None or self.best_state.keys() != state.keys() or \
                        any(self.best_state[k].shape != v.shape for k, v in state.items()):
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
    plain = (isinstance(data, EpisodeData) and not loader.num_workers and data.stacked()
             and type(loader.batch_sampler) is BatchSampler and not loader.batch_sampler.drop_last)
    shuffled = type(sampler) is RandomSampler and not sampler.replacement and sampler.num_samples == len(data) \
        and sampler.generator is not None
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


def _lean_fit(lit: LitModule, history: History, train_loader: DataLoader, val_loader: DataLoader | None,
              epochs: int, spec: Any) -> None:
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
            history.on_train_epoch_start(trainer, lit)  # type: ignore[arg-type]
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
            history.on_train_epoch_end(trainer, lit)  # type: ignore[arg-type]
            if bar is not None:
                bar.set_postfix({k: f"{float(v):.3f}" for k, v in metrics.items()}, refresh=False)
                bar.update()
            if trainer.should_stop:
                break
    finally:
        if bar is not None:
            bar.close()


def train_once(build: Callable[[], nn.Module], spec: Any, seed: int, feats: dict[str, list[Features]], y: np.ndarray,
               y_steps: list[np.ndarray] | None, tr: np.ndarray, va: np.ndarray, epochs: int, patience: int,
               weights: Any, callbacks: list[EpochCallback], keep_best: bool, sets: list[np.ndarray] | None = None,
               multi_label: str | None = None) -> tuple[nn.Module, list[dict[str, float]], int]:
    """A fresh model (seeded, from ``build``) trained on ``tr`` for up to ``epochs``, watching ``va`` when it is not
    empty; with ``keep_best`` the weights of the best epoch are restored. Returns (model, history, world size)."""
    L.seed_everything(seed, workers=True, verbose=False)
    model = build()
    targets = sets if sets is not None else y_steps if y_steps is not None else list(y)
    data = EpisodeData(feats, targets)
    train_loader = make_loader(data.subset(tr), spec.batch_size, shuffle=True, seed=seed)
    val_loader = make_loader(data.subset(va), spec.batch_size) if len(va) else None
    lit = LitModule(model, spec.lr, spec.weight_decay, weights, multi_label, spec.stream_loss)
    history = History(monitor=spec.early_stopping.monitor if val_loader else "train_loss", patience=patience,
                      min_delta=spec.early_stopping.min_delta, callbacks=callbacks, keep_best=keep_best)
    if lean(spec):
        with runtime_cuda_check():
            _lean_fit(lit, history, train_loader, val_loader, epochs, spec)
        if keep_best and history.best_state is not None:
            model.load_state_dict(history.best_state)
        return model, history.rows, 1
    trainer = L.Trainer(
        max_epochs=epochs, accelerator=spec.accelerator, devices=spec.devices, strategy=spec.strategy,
        num_nodes=spec.num_nodes, logger=False, enable_checkpointing=False, enable_model_summary=False,
        enable_progress_bar=spec.progress and sys.stderr.isatty(), deterministic=True,
        gradient_clip_val=spec.gradient_clip, callbacks=[history], num_sanity_val_steps=0,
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


def best_epoch(rows: list[dict[str, float]], monitor: str, min_delta: float = 0.0) -> int:
    """The 1-based epoch ``History`` keeps for ``monitor`` (1 when none has a finite value)."""
    best, at = None, 1
    for k, row in enumerate(rows, 1):
        if improves(row, best, monitor, min_delta):
            best, at = row, k
    return at


def fit_model(build: Callable[[], nn.Module], spec: Any, seed: int, feats: dict[str, list[Features]], y: np.ndarray,
              y_steps: list[np.ndarray] | None, groups: list[str] | None, n_classes: int,
              callbacks: list[EpochCallback], lines: TrainingLines | None = None,
              targets: list[np.ndarray] | None = None, multi_label: str | None = None,
              ) -> tuple[nn.Module, list[dict[str, float]], int, dict[str, Any]]:
    """Train with the study's ``train`` spec: early stopping on the validation part when it is large enough to
    decide (the weights of its best epoch are kept); otherwise the epoch budget comes from inner cross-validation (or
    is train.epochs) and the model trains on the whole train split, keeping its last weights (with no held-out part
    there is nothing to choose an epoch on: early stopping may still stop on the training loss).
    Returns (model, per-epoch history, processes that trained, notes on the rule).

    ``callbacks`` see one curve per split (with inner cross-validation, the folds' mean, once they are done);
    ``lines`` hears every phase as it happens: each inner fold's epochs and best epoch, then the final training."""
    from .protocol import inner_folds
    _quiet_lightning()
    stop = spec.early_stopping
    if spec.threads:
        torch.set_num_threads(spec.threads)
    weights = None
    if spec.class_weights == "balanced":
        counts = np.bincount(y, minlength=n_classes).astype(float)
        weights = torch.tensor(np.where(counts > 0, counts.sum() / (len(counts) * np.maximum(counts, 1)), 0.0),
                               dtype=torch.float32)
    tr, va = validation_split(y, groups, spec.val_fraction, seed)
    small = 0 < len(va) < stop.min_val_episodes and stop.patience > 0
    by = "" if stop.monitor == "val_loss" else f" by {stop.monitor}"  # said in the epochs rule
    def shown(phase: str) -> list[EpochCallback]:
        return [lambda e, m: lines.epoch(phase, e, spec.epochs, m)] if lines else []

    if not small:
        deciding = len(va) > 0 and stop.patience > 0  # patience 0: no stopping, the last weights
        model, history, world = train_once(build, spec, seed, feats, y, y_steps, tr, va, spec.epochs, stop.patience,
                                           weights, [*callbacks, *shown("training")], keep_best=deciding, sets=targets,
                                           multi_label=multi_label)
        unused = (f" (train.early_stopping.final ensemble unused: the validation part of {len(va)} >= "
                  f"{stop.min_val_episodes} episodes decides)" if stop.final == "ensemble" and deciding else "")
        rule = (f"early stopping on {len(va)} validation episodes{by}{unused}" if deciding else
                f"early stopping off (patience 0): {len(history)} epochs, the last weights" if stop.patience == 0 else
                "no validation part" + (f" (train.early_stopping.monitor {stop.monitor} unused: the training loss "
                                        "decides when to stop)" if stop.monitor != "val_loss" else ""))
        return model, history, world, {"epochs_rule": rule, "epochs_trained": len(history)}
    everything = np.arange(len(y))
    why = f"validation part of {len(va)} < {stop.min_val_episodes} episodes"
    curve: list[dict[str, float]] = []
    if stop.small == "inner-cv":
        if spec.strategy.startswith(("ddp_spawn", "ddp_fork", "ddp_notebook")):
            raise FwError(f"inner cross-validation ({why}) reads each fold's epochs, which processes started by "
                          f"train.strategy {spec.strategy} do not hand back: use strategy ddp or auto, a larger "
                          "val_fraction, or early_stopping.small: fixed")
        folds = inner_folds(y, groups, stop.inner_folds, seed)
        # each fold trains on the rest and stops `patience` epochs after its best epoch on its held-out part
        ensemble = stop.final == "ensemble"
        runs, best, models = [], [], []
        for k, (a, b) in enumerate(folds, 1):
            phase = f"inner fold {k}/{len(folds)}"
            if lines:
                lines.phase(f"{phase}: training on {len(a)} episodes, watching {len(b)} ({why})")
            fold_model, rows, world = train_once(build, spec, seed, feats, y, y_steps, a, b, spec.epochs,
                                                 stop.patience, weights, shown(phase), keep_best=ensemble,
                                                 sets=targets, multi_label=multi_label)
            runs.append(rows)
            if ensemble:
                models.append(fold_model)
            best.append(best_epoch(rows, stop.monitor, stop.min_delta))
            if lines:
                lines.phase(f"{phase}: best epoch {best[-1]} of {len(rows)} "
                            f"({stop.monitor} {rows[best[-1] - 1].get(stop.monitor, np.nan):.4f})")
        epochs = int(np.median(best))
        for epoch in range(max(len(r) for r in runs)):
            row: dict[str, float] = {"epoch": epoch}
            for key in ("train_loss", "val_loss", "train_acc", "val_acc", *(("epoch_seconds",) if ensemble else ())):
                values = [r[epoch][key] for r in runs if len(r) > epoch and key in r[epoch]]
                if values:
                    row[key] = float(np.mean(values))
            curve.append(row)
        rule = (f"inner-cv: {len(folds)} folds of the {len(y)} train episodes chose {epochs} epochs (the median "
                f"of the folds' best epochs{by} {', '.join(map(str, best))}); {why}")
        for row in curve:  # the pruner and progress lines see the inner folds' mean validation curve
            for callback in callbacks:
                callback(int(row["epoch"]), {k: v for k, v in row.items() if k not in ("epoch", "epoch_seconds")})
        if ensemble:  # the folds' models at their best epochs answer together; nothing is trained again
            rule = (f"inner-cv ensemble: the {len(folds)} folds' models of the {len(y)} train episodes, each at its "
                    f"best epoch{by} ({', '.join(map(str, best))}), average their probabilities; {why}")
            if lines:
                lines.phase(rule)
            return (Ensemble(models, sigmoid=multi_label == "sigmoid"), curve, world,
                    {"epochs_rule": rule, "epochs_trained": ", ".join(map(str, best))})
    else:
        epochs = spec.epochs
        rule = f"fixed: {epochs} epochs on all {len(y)} train episodes; {why}"
    if lines:
        lines.phase(f"final training: {rule}")
    final = [lambda e, m: lines.epoch("final training", e, epochs, m)] if lines else []
    model, history, world = train_once(build, spec, seed, feats, y, y_steps, everything, everything[:0], epochs, 0,
                                       weights, [*([] if curve else callbacks), *final], keep_best=False,
                                       sets=targets, multi_label=multi_label)
    for row, inner in zip(history, curve):  # the learning curve: final training + the inner folds' validation
        row.update({k: v for k, v in inner.items() if k.startswith("val_")})
    return model, history, world, {"epochs_rule": rule, "epochs_trained": epochs}


def predict_model(model: nn.Module, feats: dict[str, list[Features]], steps: bool,
                  sigmoid: bool = False) -> list[np.ndarray]:
    """Class probabilities of every episode: T x C (its valid steps) when ``steps``, else C; with ``sigmoid`` each
    class' own probability (multi-label heads), else the softmax."""
    n = len(next(iter(feats.values())))
    data = EpisodeData(feats, [0] * n)
    model.eval()
    out: list[np.ndarray] = []
    with torch.no_grad():
        for batch in make_loader(data, 64):
            logits = model(batch["inputs"])
            probs = (torch.sigmoid(logits) if sigmoid else torch.softmax(logits, dim=-1)).numpy()
            if steps:
                lengths = batch["lengths"].numpy()
                out.extend(probs[i, :lengths[i]] for i in range(len(probs)))
            else:
                out.extend(probs)
    return out



def model_outputs(model: nn.Module, feats: dict[str, list[Features]], steps: bool,
                  embedding: Callable[[Any, torch.Tensor, torch.Tensor | None], torch.Tensor]) -> tuple[np.ndarray, np.ndarray]:
    """Every episode's logits (N x C; a per-step head's averaged over its valid steps) and its embedding (N x D, from
    the head component's ``embedding``): what the unknown-anomaly scores read."""
    if isinstance(model, Ensemble):  # the ensemble's logits; the members' embeddings side by side
        parts = [model_outputs(m, feats, steps, embedding) for m in model.members]
        mean = combine(torch.as_tensor(np.stack([lg for lg, _ in parts])), model.sigmoid)
        return mean.numpy().astype(np.float64), np.concatenate([e for _, e in parts], axis=1)
    n = len(next(iter(feats.values())))
    data = EpisodeData(feats, [0] * n)
    model.eval()
    logits, embeddings = [], []
    with torch.no_grad():
        for batch in make_loader(data, 64):
            x, mask = model.head_input(batch["inputs"])
            out = model.head(x, mask)
            if steps:
                lengths = batch["lengths"]
                valid = (torch.arange(out.shape[1])[None, :] < lengths[:, None]).to(out.dtype)[:, :, None]
                out = (out * valid).sum(1) / valid.sum(1).clamp(min=1)
            logits.append(out.numpy().astype(np.float64))
            embeddings.append(embedding(model.head, x, mask).reshape(len(out), -1).numpy().astype(np.float64))
    return np.concatenate(logits), np.concatenate(embeddings)
