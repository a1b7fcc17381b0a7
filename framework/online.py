"""Online identification on a running robot: the thesis' Algorithm 1, tick by tick.

While no anomaly is detected and the task is not over: sense (a **source** gives the episode as
timestamped sensor messages, in time order), encode the new observations incrementally, fuse them,
detect (an anomaly class above ``threshold`` for ``persistence`` consecutive ticks) and identify.

Incremental inference, and what each part costs per tick:

- **fit encoders** run through their optional ``online()`` (see the contract): an object whose
  ``push(chunk)`` turns the new observations of a tick into the new feature rows (or the current
  vector) and whose ``finish()`` gives what only the end of the stream releases. Row-local encoders
  (standardize, channels, symbols, frozen frame CNNs: once per new frame) cost the new rows only.
  Default (an encoder without ``online``): :class:`PrefixEncoder` re-runs ``transform`` on the
  whole prefix and emits the rows it had not emitted: exact, but its cost grows with the episode.
- **fusions** likewise (``online()`` of the fusion). Early-window fusion (Algorithm 2) emits a fused
  step once every event stream has reached ``ws`` seconds past it and every other stream has a
  reading at or after it: its lag is ``ws`` plus one reading period, stated in the terminal.
- **torch modules** of the model run through their optional ``online()``: a *stepper* whose
  ``push(rows)`` takes the new input rows and gives the new output rows (a sequence module) or the
  current vector. Recurrent modules carry their hidden state; attention keeps the keys so far and
  only attends from the newest step; convolution stacks with a max pool keep the running maximum of
  their settled positions. Default (a module without ``online``): :class:`PrefixStepper` runs the
  module on the whole prefix (or the last ``window`` rows) every tick.
- **fit heads**: ``online()`` of the head, default :class:`PrefixHead` — the head on the prefix (or
  the last ``window`` steps) every tick.

Whole-sequence parts (CRF and HMM decoding, a non-causal transformer, attention that labels steps)
thus see the prefix during the episode; at the end of the task they label the whole sequence once,
so the episode decision equals what ``fw predict`` gives. Causal steppers are exact on their own:
their step outputs never change afterwards (``exact_rows``).

Per-step heads give the **onset**: the time of the first step of the run of steps labelled with the
detected class.
"""
from __future__ import annotations

import heapq
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from .contract import Features, optional
from .decision import majority_vote
from .episodes import Episode, Stream, storage_of

# ---- messages and live episodes -------------------------------------------------------------------


@dataclass
class Message:
    """One sensor reading as it arrives: ``t`` is when it is available (s from the episode start).

    ``data`` by storage: images — one H x W x 3 uint8 frame; wav — a chunk of float32 samples (``rate``,
    ``start`` the time of its first sample); table — one row of floats (``columns``); records — one dict."""

    t: float
    modality: str
    data: Any
    rate: float | None = None
    start: float | None = None
    columns: list[str] | None = None


@dataclass
class LiveEpisode:
    """What a source opens: the messages of one episode in time order, and what is known about it.

    ``label`` and ``onset`` may be None (unknown), or be filled in only once the messages are exhausted
    (a live simulation knows its outcome at the end). ``close()`` stops a source early."""

    id: str
    messages: Iterator[Message]
    label: str | None = None
    onset: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    close: Callable[[], None] = lambda: None


def episode_messages(episode: Episode, modalities: list[str] | None = None, audio_chunk_s: float = 0.05,
                     until: float | None = None) -> Iterator[Message]:
    """The streams of a recorded episode as messages in time order (audio in chunks of ``audio_chunk_s``)."""
    def one(stream: Stream) -> Iterator[Message]:
        kind = storage_of(stream.modality)
        times = np.asarray(stream.times, dtype=np.float64)
        if kind == "wav":
            samples = np.asarray(stream.data, dtype=np.float32)
            rate = float(stream.rate or 16000)
            n = max(1, int(round(audio_chunk_s * rate)))
            start = float(times[0]) if len(times) else 0.0
            for i in range(0, len(samples), n):
                chunk = samples[i:i + n]
                first = start + i / rate
                yield Message(first + len(chunk) / rate, stream.modality, chunk, rate=rate, start=first)
            return
        data = stream.data
        columns = list(stream.columns) if stream.columns else None
        values = np.asarray(data, dtype=np.float64).reshape(len(times), -1) if kind == "table" else None
        for i, t in enumerate(times):
            item = values[i] if values is not None else data[i]
            yield Message(float(t), stream.modality, item, columns=columns)

    wanted = [s for s in episode.streams.values() if modalities is None or s.modality in modalities]
    for msg in heapq.merge(*(one(s) for s in wanted), key=lambda m: m.t):
        if until is not None and msg.t > until:
            return
        yield msg


def chunk_stream(modality: str, messages: list[Message]) -> Stream:
    """The messages of one tick as one (short) stream, in the form encoders' ``transform`` takes."""
    kind = storage_of(modality)
    if kind == "wav":
        rate = messages[0].rate or 16000.0
        samples = np.concatenate([np.asarray(m.data, dtype=np.float32) for m in messages])
        return Stream.audio(samples, rate, start=messages[0].start if messages[0].start is not None else 0.0,
                            modality=modality)
    times = np.array([m.t for m in messages], dtype=np.float64)
    if kind == "table":
        return Stream(modality, times, np.stack([np.asarray(m.data, dtype=np.float64).reshape(-1) for m in messages]),
                      columns=messages[0].columns)
    return Stream(modality, times, [m.data for m in messages])


def _concat(a: Features | None, b: Features | None) -> Features | None:
    if a is None or (b is not None and b.kind == "vector"):
        return b
    if b is None or len(b.values) == 0:
        return a
    times = None if a.times is None or b.times is None else np.concatenate([a.times, b.times])
    return Features(np.concatenate([a.values, b.values]), times, a.kind)


def _rows(f: Features | None) -> int:
    return 0 if f is None or f.kind == "vector" else len(f.values)


def _tail(f: Features, start: int) -> Features | None:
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
        rows = _tail(out, self.emitted)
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
            self.prefix = _concat(self.prefix, item)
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


def join_streams(chunks: list[Stream]) -> Stream:
    first = chunks[0]
    kind = storage_of(first.modality)
    if kind == "wav":
        return Stream.audio(np.concatenate([np.asarray(c.data, np.float32) for c in chunks]), first.rate or 16000,
                            start=float(first.times[0]) if len(first.times) else 0.0, modality=first.modality)
    times = np.concatenate([np.asarray(c.times, np.float64) for c in chunks])
    if kind == "table":
        return Stream(first.modality, times, np.concatenate([np.asarray(c.data).reshape(len(c.times), -1)
                                                             for c in chunks]), columns=first.columns)
    return Stream(first.modality, times, [x for c in chunks for x in c.data])


class PrefixFusion(_WholePrefix):
    """Default ``online()`` of a fusion: ``combine`` of the prefixes (new rows emitted, or the current vector)."""

    def __init__(self, fusion: Any):
        super().__init__()
        self.fusion = fusion
        self.prefix: dict[str, Features | None] = {}

    def push(self, new: dict[str, Features | None]) -> Features | None:
        for name, f in new.items():
            self.prefix[name] = _concat(self.prefix.get(name), f)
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
        self.prefix = _concat(self.prefix, item)
        seen = self.prefix if self.window is None else _tail(self.prefix, max(0, len(self.prefix.values) - self.window))
        if not self.steps:
            return np.asarray(self.head.predict_proba([seen])[0], dtype=np.float64)
        labels = self.head.predict_steps([seen])[0]
        return np.eye(self.n)[np.asarray(labels[-len(item.values):], dtype=int)]

    def whole(self) -> np.ndarray | None:
        """Per-step probabilities of the whole sequence (the end of the task)."""
        if self.prefix is None or not self.steps:
            return None
        return np.eye(self.n)[np.asarray(self.head.predict_steps([self.prefix])[0], dtype=int)]


def _online_of(component: Any, default: Callable[[Any], Any]) -> Any:
    """The component's own stepper (the contract's optional ``online()``), else ``default(component)``."""
    stepper = optional(component, "online")()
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
            self.rows = self.rows[-self.window:]
        out = self.module(self.rows[None], None)[0]
        return out if out.ndim == 1 else out[-len(x):]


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
        fmap = self.module.feature_map(self.buffer[a - self.offset:][None])  # 1 x C x T' x ...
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
            self.buffer = self.buffer[cut - self.offset:]
            self.offset = cut
        return self.module.from_pooled(pooled[None])[0]


def stepper_for(module: Any, window: int | None = None) -> Any:
    """A torch module's own ``online()`` stepper (with a ``window``: only an exact one), else PrefixStepper."""
    stepper = optional(module, "online")()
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
        self.exact = all(optional(s, "exact_rows") for chain in self.steppers.values() for s in chain) and \
            optional(self.head, "exact_rows") and window is None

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
            fused = self.model.fusion({n: (v if not isinstance(v, _Seq) else v.values)[None] for n, v in self.latest.items()})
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
        from .training import collate
        feats = {}
        for name, parts in self.inputs.items():
            if not parts:
                return None
            whole = parts[0]
            for p in parts[1:]:
                whole = _concat(whole, p)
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
    from .training import Ensemble
    return EnsembleOnline(model, window) if isinstance(model, Ensemble) else ModelOnline(model, window)


# ---- the online pipeline ------------------------------------------------------------------------------


class BackgroundEncoding:
    """One stream's fit encoders in a worker thread, off the decision tick (for a stream whose stepper says
    ``background``: a frame CNN, whose forward takes longer than a tick may).

    Each tick hands the new messages over at once and takes back the features of the messages handed over at
    least ``lag_s`` before, waiting only for those. So the decision sees a frame's features ``lag_s`` after the
    tick it arrived in, at any pace — the online trajectory does not depend on the machine's load —, and the
    tick never waits as long as the worker keeps up (a frame's forward within ``lag_s``). With ``wait`` False
    (a robot's control loop, which must never block) a tick takes only what the worker has finished: a worker
    that falls behind (a loaded machine) then delays the features by more than ``lag_s`` instead of the tick,
    and ``behind`` counts the hand-overs due but not yet back. The end of the task takes back everything."""

    def __init__(self, encode: Callable[[list[Message], bool], Features | None], lag_s: float, wait: bool = True):
        from concurrent.futures import ThreadPoolExecutor
        self.encode, self.lag_s, self.wait = encode, lag_s, wait
        self.behind = 0
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="fw-encode")
        self.jobs: list[tuple[float, Any]] = []
        self.cpu_ms = 0.0  # the worker's CPU time for the jobs taken back since the caller last reset it
        self.wait_ms = 0.0  # how long the ticks waited for the worker, likewise

    def _job(self, msgs: list[Message], final: bool) -> tuple[Features | None, float]:
        c0 = time.thread_time()
        out = self.encode(msgs, final)
        return out, (time.thread_time() - c0) * 1000

    def hand_over(self, t: float, msgs: list[Message], final: bool) -> None:
        if msgs or final:
            self.jobs.append((t, self.pool.submit(self._job, msgs, final)))

    def take(self, t: float, final: bool) -> Features | None:
        out = None
        while self.jobs and (final or self.jobs[0][0] <= t - self.lag_s + 1e-9):
            if not (final or self.wait or self.jobs[0][1].done()):
                break
            _, job = self.jobs.pop(0)
            t0 = time.perf_counter()
            features, cpu_ms = job.result()
            self.wait_ms += (time.perf_counter() - t0) * 1000
            self.cpu_ms += cpu_ms
            out = _concat(out, features)
        self.behind = sum(when <= t - self.lag_s + 1e-9 for when, _ in self.jobs)
        return out

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class TickResult:
    t: float
    probs: np.ndarray | None  # the newest step's (per-step head) or the episode's probabilities so far
    new_steps: int = 0


class OnlineSession:
    """A trained pipeline consuming one episode's messages; ``tick(t)`` after the messages up to ``t``."""

    def __init__(self, pipe: Any, window: int | None = None, background_lag: float = 0.0, background_wait: bool = True):
        self.pipe = pipe
        plan = pipe.plan
        self.classes = pipe.classes
        self.safe = pipe.index.get(pipe.safe_class)
        self.steps = plan.steps
        self.modality = {n: p.modality for n, p in plan.streams.items()}
        self.pending: dict[str, list[Message]] = {n: [] for n in plan.streams}
        self.encoders = {n: [_online_of(e, PrefixEncoder) for e in encs] for n, encs in pipe.fit_encoders.items()}
        self.fusion = _online_of(pipe.fusion, PrefixFusion) if pipe.fusion is not None and plan.fusion_side == "fit" \
            else None
        self.model = model_online(pipe.model, window) if plan.neural else None
        self.head = None if plan.neural else _online_of(pipe.head, lambda h: PrefixHead(h, self.steps, len(self.classes),
                                                                                          window))
        self.window = window
        self.step_times: list[float] = []
        self.step_probs: list[np.ndarray] = []
        self.current: np.ndarray | None = None
        self._by_modality: dict[str, list[str]] = {}
        for n, m in self.modality.items():
            self._by_modality.setdefault(m, []).append(n)
        # streams whose encoders run off the tick (background_lag 0: every encoder on the tick)
        self.background = {n: BackgroundEncoding(lambda msgs, final, n=n: self._encode_messages(n, msgs, final),
                                                 background_lag, background_wait)
                           for n, steppers in self.encoders.items()
                           if background_lag > 0 and any(optional(s, "background") for s in steppers)}

    @property
    def lags(self) -> dict[str, float]:
        """How far (s) behind its newest observation each stream's features reach the head: its encoders' own lag
        (e.g. a sound fragment's length), the worker's for a background stream, and the fusion's window."""
        fusion = float(optional(self.fusion, "lag_s") or 0.0) if self.fusion is not None else 0.0
        out = {}
        for name, steppers in self.encoders.items():
            own = sum(float(optional(s, "lag_s") or 0.0) for s in steppers)
            worker = self.background[name].lag_s if name in self.background else 0.0
            out[name] = round(own + worker + fusion, 4)
        return out

    @property
    def lag_s(self) -> float:
        """The largest of :attr:`lags`: how long after it happens everything the model reads of a moment is in."""
        return max(self.lags.values(), default=0.0)

    def take_background_ms(self) -> tuple[float, float]:
        """The workers' CPU time (ms) for the features taken back since the last call, and how long the ticks
        waited for them."""
        cpu, wait = sum(b.cpu_ms for b in self.background.values()), sum(b.wait_ms for b in self.background.values())
        for b in self.background.values():
            b.cpu_ms = b.wait_ms = 0.0
        return cpu, wait

    def push(self, msg: Message) -> None:
        for name in self._by_modality.get(msg.modality, ()):
            self.pending[name].append(msg)

    def _encode(self, name: str, t: float, final: bool) -> Features | None:
        msgs, self.pending[name] = self.pending[name], []
        worker = self.background.get(name)
        if worker is None:
            return self._encode_messages(name, msgs, final)
        worker.hand_over(t, msgs, final)
        return worker.take(t, final)

    def _encode_messages(self, name: str, msgs: list[Message], final: bool) -> Features | None:
        item: Any = chunk_stream(self.modality[name], msgs) if msgs else None
        encoders = self.encoders[name]
        if not encoders:
            return self.pipe._raw_features(name, item) if item is not None else None
        for enc_online, enc in zip(encoders, self.pipe.fit_encoders[name]):
            out = None
            if item is not None:
                out = enc.transform(item) if isinstance(item, Features) and item.kind == "vector" else enc_online.push(item)
            if final:
                out = _concat(out, optional(enc_online, "finish")())
            item = out
            if item is None and not final:
                return None
        if item is not None and not isinstance(item, Features):
            item = self.pipe._raw_features(name, item)
        return item

    def _advance(self, t: float, final: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        new = {name: self._encode(name, t, final) for name in self.pending}
        if self.fusion is not None:
            fused = self.fusion.push(new) if any(v is not None for v in new.values()) else None
            if final:
                fused = _concat(fused, optional(self.fusion, "finish")())
            new = {"fused": fused}
        if self.model is not None:
            return self.model.push(new)
        (item,) = new.values()
        if item is None or _rows(item) == 0 and item.kind == "sequence":
            return None, None
        out = self.head.push(item)
        if out is not None and out.ndim == 2:
            return out, item.times
        return out, None

    def _record(self, probs: np.ndarray | None, times: np.ndarray | None) -> int:
        if probs is None:
            return 0
        if probs.ndim == 2:
            if len(probs) == 0:
                return 0
            self.step_probs.extend(probs)
            self.step_times.extend(np.asarray(times, dtype=np.float64).tolist())
            self.current = probs[-1]
            return len(probs)
        self.current = probs
        return 0

    def tick(self, t: float) -> TickResult:
        n = self._record(*self._advance(t, final=False))
        return TickResult(t, self.current, n)

    def close(self) -> None:
        for worker in self.background.values():
            worker.close()

    def finish(self, t: float) -> tuple[TickResult, dict[str, Any]]:
        """The last tick (everything flushed) and the episode decision, as offline prediction gives it."""
        n = self._record(*self._advance(t, final=True))
        result = TickResult(t, self.current, n)
        decision: dict[str, Any] = {}
        if self.steps:
            probs = np.asarray(self.step_probs) if self.step_probs else np.zeros((0, len(self.classes)))
            whole = None
            if self.model is not None and not self.model.exact:
                whole = self.model.whole()
            elif self.head is not None and not optional(self.head, "exact_rows"):
                whole = self.head.whole()
            if whole is not None and len(whole) == len(probs):
                probs = whole
            step_pred = probs.argmax(axis=1) if len(probs) else np.zeros(0, int)
            safe = self.safe if self.pipe.plan.study.vote == "anomalies" else None
            pred, votes = majority_vote(step_pred, len(self.classes), safe)
            decision = {"pred": pred, "probs": votes, "step_pred": step_pred, "step_times": np.asarray(self.step_times)}
        else:
            probs = self.current if self.current is not None else np.full(len(self.classes), 1.0 / len(self.classes))
            if self.model is not None and not self.model.exact:
                whole = self.model.whole()
                probs = whole if whole is not None else probs
            decision = {"pred": int(np.argmax(probs)), "probs": probs}
        return result, decision

    def onset(self, cls: int) -> float | None:
        """Per-step heads: the time of the first step of the newest run of steps labelled ``cls``."""
        if not self.step_probs:
            return None
        i = len(self.step_probs) - 1
        if int(np.argmax(self.step_probs[i])) != cls:
            return None
        while i > 0 and int(np.argmax(self.step_probs[i - 1])) == cls:
            i -= 1
        return float(self.step_times[i])


def onset_of(times: np.ndarray, step_pred: np.ndarray, cls: int, persistence: int = 1) -> float | None:
    """The time the anomaly ``cls`` started: the first step of the first run of ``persistence`` steps labelled so."""
    run = 0
    for i, label in enumerate(np.asarray(step_pred)):
        run = run + 1 if int(label) == cls else 0
        if run >= persistence:
            return float(times[i - run + 1])
    return None


# ---- detection -------------------------------------------------------------------------------------------


class Detector:
    """An anomaly class is detected once it is the most probable with probability >= ``threshold`` on
    ``persistence`` consecutive ticks."""

    def __init__(self, safe: int | None, threshold: float, persistence: int):
        self.safe, self.threshold, self.persistence = safe, threshold, persistence
        self.candidate: int | None = None
        self.run = 0

    def update(self, probs: np.ndarray | None) -> int | None:
        if probs is None:
            return None
        c = int(np.argmax(probs))
        if c != self.safe and probs[c] >= self.threshold:
            self.run = self.run + 1 if c == self.candidate else 1
            self.candidate = c
        else:
            self.candidate, self.run = None, 0
        return self.candidate if self.run >= self.persistence else None


@dataclass
class OnlineSettings:
    tick: float = 0.1
    threshold: float = 0.8
    persistence: int = 3
    background_lag: float = 0.2  # s a background encoder (a frame CNN) may take before the decision needs it; 0: on the tick
    background_wait: bool = True  # a tick waits for the background features due (False: takes what is ready, never waits)


def run_online(pipe: Any, live: LiveEpisode, settings: OnlineSettings, stop_at_detection: bool = True,
               speed: float | None = None, window: int | None = None,
               on_tick: Callable[[dict[str, Any]], None] | None = None,
               on_message: Callable[[Message], None] | None = None) -> dict[str, Any]:
    """Algorithm 1 over one live episode. Returns the tick rows and the summary (``ticks``, ``summary``).
    ``on_tick`` sees every tick's row, ``on_message`` every message as it arrives (a live view)."""
    session = OnlineSession(pipe, window, settings.background_lag, settings.background_wait)
    detector = Detector(session.safe, settings.threshold, settings.persistence)
    classes = pipe.classes
    rows: list[dict[str, Any]] = []
    detection: dict[str, Any] | None = None
    started = time.perf_counter()
    next_tick = settings.tick
    last_t = 0.0

    def tick(t: float, final: bool = False) -> dict[str, Any] | None:
        nonlocal detection
        if speed:
            wait = started + t / speed - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        t0, c0 = time.perf_counter(), time.thread_time()
        if final:
            result, decision = session.finish(t)
        else:
            result, decision = session.tick(t), None
        latency, cpu = time.perf_counter() - t0, time.thread_time() - c0
        found = detector.update(result.probs) if detection is None else None
        row: dict[str, Any] = {"t": round(t, 4), "probs": None if result.probs is None else
                               {c: round(float(p), 5) for c, p in zip(classes, result.probs)},
                               "detected": detection is not None or found is not None,
                               "class": classes[int(np.argmax(result.probs))] if result.probs is not None else None,
                               "steps": result.new_steps, "latency_ms": round(latency * 1000, 3),
                               "cpu_ms": round(cpu * 1000, 3)}
        if session.background:  # the workers' CPU for the features this tick took back, and the tick's wait for them
            cpu_ms, wait_ms = session.take_background_ms()
            row["background_cpu_ms"], row["wait_ms"] = round(cpu_ms, 3), round(wait_ms, 3)
            row["background_behind"] = sum(b.behind for b in session.background.values())
        if found is not None:
            detection = {"t": t, "class": classes[found], "onset": session.onset(found) if session.steps else None}
            row["class"] = classes[found]
            row["onset"] = detection["onset"]
        rows.append(row)
        if on_tick:
            on_tick(row)
        return decision

    decision = None
    try:
        for msg in live.messages:
            while msg.t > next_tick + 1e-9:
                tick(next_tick)
                last_t = next_tick
                next_tick = round(next_tick + settings.tick, 9)
                if detection is not None and stop_at_detection:
                    break
            if detection is not None and stop_at_detection:
                break
            session.push(msg)
            if on_message:
                on_message(msg)
            last_t = max(last_t, msg.t)
        if detection is None or not stop_at_detection:
            decision = tick(max(last_t, next_tick if next_tick <= last_t + settings.tick else last_t), final=True)
    finally:
        session.close()
        live.close()
    if decision is None:  # stopped at the detection: the decision is the detection
        decision = {"pred": classes.index(detection["class"]), "probs": session.current}
    truth = live.label
    summary: dict[str, Any] = {
        "episode": live.id, "detected": detection is not None,
        "detected_at": None if detection is None else round(detection["t"], 4),
        "class": detection["class"] if detection else classes[decision["pred"]],
        "final_class": classes[decision["pred"]],
        "onset": None if detection is None or detection["onset"] is None else round(detection["onset"], 4),
        "true": truth, "true_onset": live.onset, "source": dict(live.meta), "ticks": len(rows), "lag_s": session.lag_s,
        "lags_s": session.lags, "background": sorted(session.background),
        "settings": {"tick": settings.tick, "threshold": settings.threshold, "persistence": settings.persistence,
                     "window": window, "background_lag": settings.background_lag,
                     "background_wait": settings.background_wait},
    }
    if getattr(pipe, "detector", None) is not None:  # unknown anomalies: the decided tick's probabilities (msp)
        from .openset import unknown_from_probs
        at = next((list(r["probs"].values()) for r in rows if r["detected"] and r["probs"]), None)
        at = at if at is not None else decision["probs"]
        if at is not None:
            summary["unknown"] = unknown_from_probs(pipe.detector, np.asarray(at, dtype=float))
    if detection is not None and live.onset is not None:
        summary["delay_s"] = round(detection["t"] - live.onset, 4)
    if detection is not None and detection["onset"] is not None and live.onset is not None:
        summary["onset_error_s"] = round(detection["onset"] - live.onset, 4)
    if session.steps and "step_pred" in decision and truth is not None:
        pred_cls = decision["pred"]
        if pred_cls != session.safe:
            onset = onset_of(decision["step_times"], decision["step_pred"], pred_cls)
            summary["final_onset"] = None if onset is None else round(onset, 4)
    # the first tick also pays one-time set-up (lazy imports, JIT compilation, weights): reported on its own
    latencies = np.array([r["latency_ms"] for r in rows[1:]]) if len(rows) > 1 else np.zeros(1)
    summary["latency_ms"] = {"p50": float(np.percentile(latencies, 50)), "p99": float(np.percentile(latencies, 99)),
                             "max": float(latencies.max()), "first_tick": rows[0]["latency_ms"] if rows else 0.0}
    return {"ticks": rows, "summary": summary, "decision": decision}


# ---- the picture ----------------------------------------------------------------------------------------


def timeline_png(rows: list[dict[str, Any]], summary: dict[str, Any], classes: list[str], path: Path) -> Path:
    """Class probabilities over time, the detection, the estimated and the true onset."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 3.6), dpi=110)
    t = np.array([r["t"] for r in rows if r["probs"] is not None])
    for c in classes:
        p = np.array([r["probs"][c] for r in rows if r["probs"] is not None])
        if len(p):
            ax.plot(t, p, label=c, lw=1.6 if p.max() > 0.3 else 0.9)
    threshold = summary["settings"]["threshold"]
    ax.axhline(threshold, color="grey", lw=0.8, ls=":", label=f"threshold {threshold:g}")
    if summary.get("true_onset") is not None:
        ax.axvline(summary["true_onset"], color="black", ls="--", lw=1.2, label=f"true onset {summary['true_onset']:.2f} s")
    if summary.get("detected"):
        ax.axvline(summary["detected_at"], color="magenta", lw=2.0,
                   label=f"detected {summary['class']} at {summary['detected_at']:.2f} s")
    if summary.get("onset") is not None:
        ax.axvline(summary["onset"], color="magenta", ls=":", lw=1.6, label=f"estimated onset {summary['onset']:.2f} s")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(left=0.0)
    ax.set_xlabel("time in the episode (s)")
    ax.set_ylabel("probability")
    truth = f", labelled {summary['true']}" if summary.get("true") else ""
    ax.set_title(f"{summary['episode']}{truth}: {'detected ' + summary['class'] if summary['detected'] else 'no anomaly detected'}"
                 f" (final decision {summary['final_class']})", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_log(rows: list[dict[str, Any]], summary: dict[str, Any], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    log = out / f"{summary['episode']}.jsonl"
    with open(log, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    doc = out / f"{summary['episode']}.summary.json"
    doc.write_text(json.dumps(summary, indent=1))
    return log, doc


# ---- online evaluation (a study's `evaluate: {online: ...}`) ------------------------------------------------


def _prediction_at(row: dict[str, Any], at: float, classes: list[str], safe: int | None) -> int:
    """What the monitor said by time ``at``: the detected class once detected, the end-of-task decision after
    the end, else the safe class."""
    if row["detected_at"] is not None and row["detected_at"] <= at + 1e-9:
        return classes.index(row["detected"])
    if at >= row["end"]:
        return classes.index(row["final"])
    return safe if safe is not None else classes.index(row["final"])


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return {"mean": float("nan"), "median": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "n": int(len(v))}


def evaluate_online(pipe: Any, episodes: list[Episode], spec: Any) -> dict[str, Any]:
    """Algorithm 1 over every episode (as fast as possible, to the end of each): per class and overall the delay
    from the true onset to the detection, identification accuracy at detection, detection rate, false alarms on
    safe episodes, onset error (per-step heads) and the earliness curve (weighted F at seconds after the onset)."""
    from .metrics import scores
    settings = OnlineSettings(spec.tick, spec.threshold, spec.persistence, spec.background_lag)
    classes, safe = pipe.classes, pipe.index.get(pipe.safe_class)
    rows = []
    latencies: list[float] = []
    modalities = sorted({p.modality for p in pipe.plan.streams.values()})
    for ep in episodes:
        live = LiveEpisode(ep.id, episode_messages(ep, modalities), label=ep.label, onset=ep.onset)
        result = run_online(pipe, live, settings, stop_at_detection=False, window=spec.window)
        s = result["summary"]
        latencies.extend(r["latency_ms"] for r in result["ticks"][1:])  # the first tick pays one-time set-up
        rows.append({"episode": ep.id, "true": ep.label, "onset": ep.onset, "detected_at": s["detected_at"],
                     "detected": s["class"] if s["detected"] else None, "estimated_onset": s["onset"],
                     "final": s["final_class"], "end": result["ticks"][-1]["t"] if result["ticks"] else 0.0})
    anomalies = [r for r in rows if r["true"] != pipe.safe_class]

    def block(subset: list[dict[str, Any]]) -> dict[str, Any]:
        det = [r for r in subset if r["detected"] is not None]
        tim = [r for r in det if r["onset"] is not None]
        est = [r for r in tim if r["estimated_onset"] is not None]
        return {"episodes": len(subset), "detection_rate": len(det) / len(subset) if subset else float("nan"),
                "accuracy_at_detection": float(np.mean([r["detected"] == r["true"] for r in det])) if det else float("nan"),
                "delay_s": _stats([r["detected_at"] - r["onset"] for r in tim]),
                "early_alarms": sum(r["detected_at"] < r["onset"] for r in tim),
                "onset_error_s": _stats([abs(r["estimated_onset"] - r["onset"]) for r in est])}

    safe_rows = [r for r in rows if r["true"] == pipe.safe_class]
    out: dict[str, Any] = {"overall": block(anomalies), "per_class": {
        c: block([r for r in anomalies if r["true"] == c]) for c in classes if c != pipe.safe_class}}
    out["false_alarms"] = {"safe_episodes": len(safe_rows), "alarms": sum(r["detected"] is not None for r in safe_rows),
                           "rate": float(np.mean([r["detected"] is not None for r in safe_rows])) if safe_rows
                           else float("nan")}
    reference = float(np.median([r["onset"] for r in anomalies if r["onset"] is not None])) \
        if any(r["onset"] is not None for r in anomalies) else 0.0
    curve = []
    y_true = np.array([classes.index(r["true"]) for r in rows])
    for after in spec.after_onset:
        y_pred = np.array([_prediction_at(r, (r["onset"] if r["onset"] is not None else reference) + after, classes, safe)
                           for r in rows])
        curve.append({"after_onset_s": float(after), "f1_weighted": scores(y_true, y_pred, classes)["f1_weighted"]})
    out["earliness"] = curve
    lat = np.asarray(latencies or [0.0])
    out["latency_ms"] = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}
    out["episodes"] = rows
    return out


def online_metrics(online: dict[str, Any]) -> dict[str, float]:
    """The numbers of :func:`evaluate_online` as flat MLflow metric names."""
    out: dict[str, float] = {}

    def put(prefix: str, b: dict[str, Any]) -> None:
        out[f"{prefix}detection_rate"] = b["detection_rate"]
        out[f"{prefix}accuracy_at_detection"] = b["accuracy_at_detection"]
        out[f"{prefix}delay_mean_s"] = b["delay_s"]["mean"]
        out[f"{prefix}delay_median_s"] = b["delay_s"]["median"]
        out[f"{prefix}onset_error_mean_s"] = b["onset_error_s"]["mean"]

    put("online_", online["overall"])
    for c, b in online["per_class"].items():
        put(f"online_{c}_", b)
    out["online_false_alarm_rate"] = online["false_alarms"]["rate"]
    for point in online["earliness"]:
        out[f"online_f1_at_{point['after_onset_s']:g}s"] = point["f1_weighted"]
    out["online_latency_p50_ms"] = online["latency_ms"]["p50"]
    out["online_latency_p99_ms"] = online["latency_ms"]["p99"]
    return {k: float(v) for k, v in out.items() if v is not None and np.isfinite(v)}


def earliness_png(curves: dict[str, list[list[dict[str, float]]]], title: str, path: Path) -> Path:
    """Weighted F against seconds after the onset: one line per row (mean over splits, band: ± std)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=110)
    for label, per_split in curves.items():
        x = np.array([p["after_onset_s"] for p in per_split[0]])
        f = np.array([[p["f1_weighted"] for p in c] for c in per_split])
        mean, std = f.mean(0), f.std(0)
        ax.plot(x, mean * 100, marker="o", label=label)
        ax.fill_between(x, (mean - std) * 100, (mean + std) * 100, alpha=0.15)
    ax.set_xlabel("seconds after the anomaly's onset")
    ax.set_ylabel("weighted F-score (%)")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if len(curves) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
