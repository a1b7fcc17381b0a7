"""Incremental inference: each part of a trained pipeline stepped tick by tick, at a cost per tick that does not
grow with the episode where the part allows it (the contract's optional ``online()``).

- **fit encoders** run through their ``online()``: an object whose ``push(chunk)`` turns the new observations of a
  tick into the new feature rows (or the current vector) and whose ``finish()`` gives what only the end of the
  stream releases. Row-local encoders (standardize, channels, symbols, frozen frame CNNs: once per new frame) cost
  the new rows only. Default (an encoder without ``online``): :class:`PrefixEncoder` re-runs ``transform`` on the
  whole prefix and emits the rows it had not emitted: exact, but its cost grows with the episode.
- **fusions** likewise (``online()`` of the fusion). Early-window fusion (Algorithm 2) emits a fused step once
  every event stream has reached ``ws`` seconds past it and every other stream has a reading at or after it.
- **torch modules** of the model run through their optional ``online()``: a *stepper* whose ``push(rows)`` takes
  the new input rows and gives the new output rows (a sequence module) or the current vector. Recurrent modules
  carry their hidden state; attention keeps the keys so far and only attends from the newest step; convolution
  stacks with a max pool keep the running maximum of their settled positions. Default (a module without
  ``online``): :class:`PrefixStepper` runs the module on the whole prefix (or the last ``window`` rows) every tick.
- **fit heads**: ``online()`` of the head, default :class:`PrefixHead` — the head on the prefix (or the last
  ``window`` steps) every tick.

Whole-sequence parts (CRF and HMM decoding, a non-causal transformer, attention that labels steps) thus see the
prefix during the episode; at the end of the task they label the whole sequence once (``whole()``), so the episode
decision equals what ``fw predict`` gives. Causal steppers are exact on their own: their step outputs never change
afterwards (``exact_rows``).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .contract import Features, Interface, TrainableEncoder, optional
from .messages import join_streams


def concat_features(a: Features | None, b: Features | None) -> Features | None:
    if a is None or (b is not None and b.kind == "vector"):
        return b
    if b is None or len(b.values) == 0:
        return a
    times = None if a.times is None or b.times is None else np.concatenate([a.times, b.times])
    return Features(np.concatenate([a.values, b.values]), times, a.kind)


def row_count(f: Features | None) -> int:
    return 0 if f is None or f.kind == "vector" else len(f.values)


def tail_rows(f: Features, start: int) -> Features | None:
    if start >= len(f.values):
        return None
    return Features(f.values[start:], None if f.times is None else f.times[start:], "sequence")


# ---- default incremental encoders, fusions, heads ---------------------------------------------------


class _WholePrefix:
    """A default stepper that recomputes its component on the whole prefix: what it gives of each result is
    the current vector, or the rows it has not given yet."""

    def __init__(self) -> None:
        self.emitted = 0

    def _new(self, out: Features) -> Features | None:
        if out.kind == "vector":
            return out
        rows = tail_rows(out, self.emitted)
        self.emitted = len(out.values)
        return rows

    def finish(self) -> Features | None:
        return None


class PrefixEncoder(_WholePrefix):
    """Default ``online()`` of a fit encoder: ``transform`` of the whole prefix every push; emits the new
    rows (a sequence) or the current vector. Exact, but the cost of a push grows with the episode."""

    def __init__(self, encoder: Any):
        super().__init__()
        self.encoder = encoder
        self.prefix: Any = None

    def _append(self, item: Any) -> None:
        if isinstance(item, Features):
            self.prefix = concat_features(self.prefix, item)
        elif self.prefix is None:
            self.prefix = [item]
        else:
            self.prefix.append(item)

    def _whole(self) -> Any:
        if isinstance(self.prefix, list):
            return join_streams(self.prefix)
        return self.prefix

    def push(self, item: Any) -> Features | None:
        self._append(item)
        return self._new(self.encoder.transform(self._whole()))


class RowwiseEncoder:
    """``online()`` of a row-local encoder (each output row depends on one input row): ``transform`` of the
    new observations only."""

    def __init__(self, encoder: Any):
        self.encoder = encoder

    def push(self, item: Any) -> Features | None:
        if len(item.times if not isinstance(item, Features) else item.values) == 0:
            return None
        return self.encoder.transform(item)

    def finish(self) -> Features | None:
        return None


class StatelessRowwise:
    """Base of a fit encoder that learns nothing and maps each input row to one output row (thumbnails,
    thresholds, column picks): ``fit``, ``state`` and ``load_state`` do nothing, ``online`` is a RowwiseEncoder.
    The subclass gives ``__init__(config)`` and ``transform``."""

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        """Nothing to learn."""

    def online(self) -> RowwiseEncoder:
        """Row by row: each new observation once."""
        return RowwiseEncoder(self)

    def state(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Stateless."""


class PrefixFusion(_WholePrefix):
    """Default ``online()`` of a fusion: ``combine`` of the prefixes (new rows emitted, or the current vector)."""

    def __init__(self, fusion: Any):
        super().__init__()
        self.fusion = fusion
        self.prefix: dict[str, Features | None] = {}

    def push(self, new: dict[str, Features | None]) -> Features | None:
        for name, f in new.items():
            self.prefix[name] = concat_features(self.prefix.get(name), f)
        if any(v is None for v in self.prefix.values()) or not self.prefix:
            return None
        return self._new(self.fusion.combine(dict(self.prefix)))


class PrefixHead:
    """Default ``online()`` of a fit head: the head on the prefix (or the last ``window`` steps) each tick.

    ``push`` takes the new rows (or the current vector) and gives the new steps' class probabilities
    (one-hot rows, for a per-step head) or the episode's probabilities so far."""

    exact_rows = False

    def __init__(self, head: Any, steps: bool, n_classes: int, window: int | None = None):
        self.head, self.steps, self.n, self.window = head, steps, n_classes, window
        self.prefix: Features | None = None

    def push(self, item: Features) -> np.ndarray | None:
        if item.kind == "vector":
            return np.asarray(self.head.predict_proba([item])[0], dtype=np.float64)
        self.prefix = concat_features(self.prefix, item)
        seen = (
            self.prefix
            if self.window is None
            else tail_rows(self.prefix, max(0, len(self.prefix.values) - self.window))
        )
        if not self.steps:
            return np.asarray(self.head.predict_proba([seen])[0], dtype=np.float64)
        labels = self.head.predict_steps([seen])[0]
        return np.eye(self.n)[np.asarray(labels[-len(item.values) :], dtype=int)]

    def whole(self) -> np.ndarray | None:
        """Per-step probabilities of the whole sequence (the end of the task)."""
        if self.prefix is None or not self.steps:
            return None
        return np.eye(self.n)[np.asarray(self.head.predict_steps([self.prefix])[0], dtype=int)]


def push_chain(steppers: list[Any], item: Any, final: bool, encoders: list[Any] | None = None) -> Any:
    """One tick of a stream through its fit encoders' steppers: each gives its new output to the next, and at the end
    of the stream (``final``) each also gives what only the end releases. None when a stepper has nothing yet. With
    ``encoders`` (the steppers' encoders), a vector reaching an encoder is transformed, not pushed."""
    for i, stepper in enumerate(steppers):
        out = None
        if item is not None:
            vector = encoders is not None and isinstance(item, Features) and item.kind == "vector"
            out = encoders[i].transform(item) if vector else stepper.push(item)
        if final:
            out = concat_features(out, optional(stepper, "finish")())
        item = out
        if item is None and not final:
            return None
    return item


def online_of(component: Any, default: Callable[[Any], Any], interface: type[Interface]) -> Any:
    """The component's own stepper (``online()`` of its contract ``interface``), else ``default(component)``."""
    stepper = optional(component, "online", interface)()
    return stepper if stepper is not None else default(component)


# ---- torch steppers ---------------------------------------------------------------------------------


class PrefixStepper:
    """Default stepper of a torch module without ``online()``: the module on the whole prefix (or the last
    ``window`` rows) every push. A sequence module gives its output rows for the new input rows."""

    exact_rows = False

    def __init__(self, module: Any, window: int | None = None):
        self.module, self.window = module, window
        self.rows: Any = None

    def push(self, x: Any) -> Any:
        import torch

        self.rows = x if self.rows is None else torch.cat([self.rows, x])
        if self.window is not None and len(self.rows) > self.window:
            self.rows = self.rows[-self.window :]
        out = self.module(self.rows[None], None)[0]
        return out if out.ndim == 1 else out[-len(x) :]


class ConvMaxStepper:
    """Stepper of a convolution stack along time followed by a max over time (and any other axes).

    The module gives ``time_layers()`` — (kernel, stride, padding) along time of each layer —,
    ``feature_map(x)`` (B x T x D -> B x C x T' x ...) and ``from_pooled(p)`` (B x C -> output). Settled
    positions (whose receptive field lies inside the data) are folded into a running maximum once; the
    few positions that still read the zero padding at the end are recomputed from a short tail each
    push. Exactly the prefix's output, at a cost that does not grow with the episode."""

    exact_rows = True

    def __init__(self, module: Any):
        self.module = module
        layers = module.time_layers()
        stride, pad, field_ = 1, 0, 1
        for k, s, p in layers:
            pad += p * stride
            field_ += (k - 1) * stride
            stride *= s
        self.S, self.P, self.R = stride, pad, field_
        self.buffer: Any = None  # input rows from index self.offset on
        self.offset = 0
        self.total = 0
        self.settled = 0  # output positions folded into self.best
        self.best: Any = None

    def push(self, x: Any) -> Any:
        import torch

        if len(x):
            self.buffer = x if self.buffer is None else torch.cat([self.buffer, x])
            self.total += len(x)
        if self.buffer is None:
            return None
        S, P, R, T = self.S, self.P, self.R, self.total
        # the segment starts at a multiple of the total stride, early enough for the first unsettled position
        first = self.settled * S - P
        a = max(0, (first // S) * S) if first > 0 else 0
        a = min(a, max(0, ((T - R - S) // S) * S))
        a = max(a, self.offset)
        a = self.offset + ((a - self.offset) // S) * S
        fmap = self.module.feature_map(self.buffer[a - self.offset :][None])  # 1 x C x T' x ...
        flat = fmap.reshape(fmap.shape[0], fmap.shape[1], fmap.shape[2], -1).amax(dim=3)[0]  # C x T'
        base = a // S  # the segment's first output position, in the prefix's numbering
        settled_now = max(0, (T - R + P) // S + 1) if T >= R - P else 0
        lo = max(self.settled, base) - base
        hi = max(lo, min(settled_now - base, flat.shape[1]))
        if hi > lo:
            part = flat[:, lo:hi].amax(dim=1)
            self.best = part if self.best is None else torch.maximum(self.best, part)
            self.settled = base + hi
        pooled = self.best
        if flat.shape[1] > hi:
            tail = flat[:, hi:].amax(dim=1)
            pooled = tail if pooled is None else torch.maximum(pooled, tail)
        # keep the rows the next push needs
        keep = max(0, ((self.settled * S - P) // S) * S)
        keep = min(keep, max(0, ((T - R - S) // S) * S))
        if keep > self.offset:
            cut = self.offset + ((keep - self.offset) // S) * S
            self.buffer = self.buffer[cut - self.offset :]
            self.offset = cut
        return self.module.from_pooled(pooled[None])[0]


def stepper_for(module: Any, window: int | None = None) -> Any:
    """A torch module's own ``online()`` stepper (with a ``window``: only an exact one), else PrefixStepper."""
    stepper = optional(module, "online", TrainableEncoder)()  # (its build's module may give one: see there)
    if stepper is None or (window is not None and not optional(stepper, "exact_rows")):
        return PrefixStepper(module, window)
    return stepper


class _Seq:
    """New rows of a sequence inside the model (a tensor) with their times."""

    def __init__(self, values: Any, times: np.ndarray | None):
        self.values, self.times = values, times


class ModelOnline:
    """The trained ComposedModel stepped tick by tick."""

    def __init__(self, model: Any, window: int | None = None):
        self.model = model.eval()
        self.steppers = {n: [stepper_for(m, window) for m in chain] for n, chain in model.chains.items()}
        self.head = stepper_for(model.head, window)
        self.latest: dict[str, Any] = {}
        self.inputs: dict[str, list[Features]] = {n: [] for n in model.chains}
        self.exact = (
            all(optional(s, "exact_rows") for chain in self.steppers.values() for s in chain)
            and optional(self.head, "exact_rows")
            and window is None
        )

    def push(self, new: dict[str, Features | None]) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(probabilities of the new steps T x C and their times) for a per-step head, else (vector, None)."""
        import torch

        with torch.no_grad():
            return self._push(new)

    def _push(self, new: dict[str, Features | None]) -> tuple[np.ndarray | None, np.ndarray | None]:
        import torch

        for name, chain in self.model.chains.items():
            f = new.get(name)
            if f is None or (f.kind == "sequence" and len(f.values) == 0):
                continue
            self.inputs[name].append(f)
            x: Any = torch.as_tensor(np.asarray(f.values), dtype=torch.float32)
            x = _Seq(x, f.times) if f.kind == "sequence" else x
            for module, stepper in zip(chain, self.steppers[name]):
                if isinstance(x, _Seq):
                    out = stepper.push(x.values)
                    if out is None:
                        x = None
                        break
                    x = _Seq(out, x.times) if out.ndim == 2 else out
                else:
                    x = module(x[None], None)[0]
            if x is not None:
                self.latest[name] = x
        if len(self.latest) < len(self.model.chains):
            return None, None
        if self.model.fusion is not None:
            fused = self.model.fusion(
                {n: (v if not isinstance(v, _Seq) else v.values)[None] for n, v in self.latest.items()}
            )
            return torch.softmax(self.model.head(fused, None)[0], dim=-1).numpy(), None
        (x,) = self.latest.values()
        if isinstance(x, _Seq):
            name = next(iter(self.latest))
            del self.latest[name]  # rows are consumed once
            out = self.head.push(x.values)
            if out.ndim == 2:
                return torch.softmax(out, dim=-1).numpy(), x.times
            return torch.softmax(out, dim=-1).numpy(), None
        return torch.softmax(self.model.head(x[None], None)[0], dim=-1).numpy(), None

    def whole(self) -> np.ndarray | None:
        """The model on everything it was given, once (what offline prediction computes)."""
        import torch
        from .batches import collate

        feats = {}
        for name, parts in self.inputs.items():
            if not parts:
                return None
            whole = parts[0]
            for p in parts[1:]:
                whole = concat_features(whole, p)
            feats[name] = whole
        batch = collate([(feats, 0)])
        with torch.no_grad():
            return torch.softmax(self.model(batch["inputs"]), dim=-1)[0].numpy()


class EnsembleOnline:
    """An ensemble (``train.early_stopping.final: ensemble``) stepped tick by tick: every member's ModelOnline, their
    probabilities averaged, as the ensemble does offline."""

    def __init__(self, model: Any, window: int | None = None):
        self.parts = [ModelOnline(m, window) for m in model.members]
        self.exact = all(part.exact for part in self.parts)

    def push(self, new: dict[str, Features | None]) -> tuple[np.ndarray | None, np.ndarray | None]:
        outs = [part.push(new) for part in self.parts]
        if any(probs is None for probs, _ in outs):
            return None, None
        return np.mean([probs for probs, _ in outs], axis=0), outs[0][1]

    def whole(self) -> np.ndarray | None:
        outs = [part.whole() for part in self.parts]
        return None if any(o is None for o in outs) else np.mean(outs, axis=0)


def model_online(model: Any, window: int | None = None) -> "ModelOnline | EnsembleOnline":
    from .model import Ensemble

    return EnsembleOnline(model, window) if isinstance(model, Ensemble) else ModelOnline(model, window)
