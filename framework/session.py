"""A trained pipeline consuming one episode's messages tick by tick (the identifier of Algorithm 1, online).

:class:`OnlineSession` routes each message to the streams that read its modality, steps their encoders, the fusion
and the model (:mod:`fw.framework.steppers`) at every ``tick(t)``, and gives the newest class probabilities; its
``finish`` gives the end-of-task decision as offline prediction does. :class:`BackgroundEncoding` runs a heavy
stream's encoders (a frame CNN) in a worker thread, off the decision tick.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial
from typing import Any, Callable

import numpy as np

from .contract import Features, FitEncoder, FitHead, Fusion, optional
from .decision import majority_vote
from .messages import Message, chunk_stream
from .steppers import (
    PrefixEncoder,
    push_chain,
    PrefixFusion,
    PrefixHead,
    concat_features,
    model_online,
    online_of,
    row_count,
)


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
            out = concat_features(out, features)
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
        self.encoders = {
            n: [online_of(e, PrefixEncoder, FitEncoder) for e in encs] for n, encs in pipe.fit_encoders.items()
        }
        self.fusion = (
            online_of(pipe.fusion, PrefixFusion, Fusion)
            if pipe.fusion is not None and plan.fusion_side == "fit"
            else None
        )
        self.model = model_online(pipe.model, window) if plan.neural else None
        self.head = (
            None
            if plan.neural
            else online_of(pipe.head, lambda h: PrefixHead(h, self.steps, len(self.classes), window), FitHead)
        )
        self.window = window
        self.step_times: list[float] = []
        self.step_probs: list[np.ndarray] = []
        self.current: np.ndarray | None = None
        self._by_modality: dict[str, list[str]] = {}
        for n, m in self.modality.items():
            self._by_modality.setdefault(m, []).append(n)
        # streams whose encoders run off the tick (background_lag 0: every encoder on the tick)
        self.background = {
            n: BackgroundEncoding(partial(self._encode_messages, n), background_lag, background_wait)
            for n, steppers in self.encoders.items()
            if background_lag > 0 and any(optional(s, "background") for s in steppers)
        }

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
        item = push_chain(encoders, item, final, self.pipe.fit_encoders[name])
        if item is not None and not isinstance(item, Features):
            item = self.pipe._raw_features(name, item)
        return item

    def _advance(self, t: float, final: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        new = {name: self._encode(name, t, final) for name in self.pending}
        if self.fusion is not None:
            fused = self.fusion.push(new) if any(v is not None for v in new.values()) else None
            if final:
                fused = concat_features(fused, optional(self.fusion, "finish")())
            new = {"fused": fused}
        if self.model is not None:
            return self.model.push(new)
        assert self.head is not None  # a fit pipeline steps its head where a neural one steps its model
        (item,) = new.values()
        if item is None or row_count(item) == 0 and item.kind == "sequence":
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
