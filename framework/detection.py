"""Algorithm 1's first stage: a study's ``detect:`` fitted, calibrated and run tick by tick.

A **detector** (kind ``detector``, see the contract) scores one row per tick. For a detector with ``input: streams``
the rows come from a :class:`Feed`: the streams it reads (``DetectPlan.streams``) through their fit encoders, each
stream's new rows of the tick summed up as their mean and their maximum (its last summary held when a tick brought
none, zeros before its first row). The feed runs the encoders' steppers on the messages of each tick, online in
``fw monitor`` and offline alike (:func:`replay`: an episode replayed as messages), so the rows a detector is fitted
and calibrated on are the rows it sees on the robot. A detector with ``input: probabilities`` reads the identifier's
class probabilities each tick and gives its own threshold.

**Calibration** (:func:`fit_detection`): the safe training episodes are cut into ``detect.folds`` folds; each fold's
episodes are scored by the detector fitted without them (its streams' encoders too: their statistics are part of
its fit), and the highest score of each (its *maximum*: the score
that decides whether the episode would have raised an alarm) is kept. A detector whose scores keep their scale from
one fit to the next (tag ``refit``, the default) is then fitted on every fit episode; one whose scale moves (a
network trained from a random start) runs as fitted without the first fold, calibrated on that fold alone. The threshold is the value those held-out
maxima exceed in at most a share ``detect.false_alarms`` of safe episodes: their empirical quantile (the
``ceil((n + 1)(1 - budget))``-th smallest of n, as split-conformal prediction takes it) when there are enough of
them, else the quantile of a Gumbel law fitted to them by moments (extreme-value theory: a maximum's law), never
below the largest one seen. The threshold, the held-out
maxima and how the threshold was found are saved with the model and logged.

The **onset** at a detection: the first tick of the run of ticks, ending at the detection, whose scores all exceed
the calibration's ``onset_level`` (the 95th percentile of the held-out safe ticks' scores).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from .contract import Detector, Features, FitEncoder, optional
from .episodes import Episode
from .errors import ComponentError, FwError
from .messages import Message, chunk_stream, episode_messages, tick_batches
from .steppers import RowwiseEncoder, online_of, push_chain

EULER = 0.5772156649015329


def row_width(dims: dict[str, int]) -> int:
    """The width of a feed's row: each stream's mean and maximum, side by side."""
    return sum(2 * d for d in dims.values())


class Feed:
    """The rows a stream-reading detector sees: one per tick, each stream's new rows summed up (mean, max)."""

    def __init__(
        self,
        streams: dict[str, Any],
        encoders: dict[str, list[Any]],
        dims: dict[str, int],
        record: bool = False,
        inputs: dict[str, tuple[int, list[list[Any]]]] | None = None,
    ):
        """``record``: keep, for every tick, what each stream's chain gives after each of its encoders
        (``recorded[name][tick][k]``: after the first k + 1). ``inputs``: stream -> (j, such a record): the
        stream's chain starts at encoder j from what the record says the first j gave, its messages unread (the
        same rows: each stepper sees the same items in the same order)."""
        self.names = sorted(streams)
        self.record = record
        self.recorded: dict[str, list[list[Any]]] = {n: [] for n in self.names}
        self.inputs = inputs or {}
        self.ticks = 0
        self.modality = {n: streams[n].modality for n in self.names}
        self.dims = dims
        self.steppers = {n: [online_of(e, RowwiseEncoder, FitEncoder) for e in encoders[n]] for n in self.names}
        self.encoders = encoders
        self.pending: dict[str, list[Message]] = {n: [] for n in self.names}
        self.held = {n: np.zeros(2 * dims[n]) for n in self.names}
        self._by_modality: dict[str, list[str]] = {}
        for n in self.names:
            self._by_modality.setdefault(self.modality[n], []).append(n)

    @property
    def modalities(self) -> list[str]:
        return sorted(set(self.modality.values()))

    def push(self, msg: Message) -> None:
        for name in self._by_modality.get(msg.modality, ()):
            self.pending[name].append(msg)

    def _rows(self, name: str, final: bool) -> np.ndarray | None:
        msgs, self.pending[name] = self.pending[name], []
        steppers = self.steppers[name]
        if name in self.inputs:
            j, record = self.inputs[name]
            item = push_chain(steppers[j:], record[self.ticks][j - 1], final) if j else None
        else:
            item = chunk_stream(self.modality[name], msgs) if msgs else None
            if self.record:
                after = []
                for stepper in steppers:
                    item = push_chain([stepper], item, final)
                    after.append(item)
                self.recorded[name].append(after)
            else:
                item = push_chain(steppers, item, final)
        if item is None:
            return None
        if not isinstance(item, Features):
            item = Features.from_stream(item)
        values = np.asarray(item.values, dtype=np.float64).reshape(-1, self.dims[name])
        return values if len(values) else None

    def tick(self, final: bool = False) -> np.ndarray:
        parts = []
        for name in self.names:
            rows = self._rows(name, final)
            if rows is not None:
                self.held[name] = np.concatenate([rows.mean(axis=0), rows.max(axis=0)])
            parts.append(self.held[name])
        self.ticks += 1
        return np.concatenate(parts)


def replay(episode: Episode, make_feed: Any, tick: float, feed: Feed | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An episode's tick times and rows (T x D), as the feed gives them online (``feed``: this one, else a new
    one from ``make_feed``)."""
    feed = feed if feed is not None else make_feed()
    times, rows = [], []
    for t, batch, last in tick_batches(episode_messages(episode, feed.modalities), tick):
        for msg in batch:
            feed.push(msg)
        times.append(t)
        rows.append(feed.tick(final=last))
    return np.asarray(times), np.stack(rows) if rows else np.zeros((0, row_width(feed.dims)))


def threshold_for(maxima: np.ndarray, budget: float) -> tuple[float, str]:
    """The threshold that the held-out safe maxima exceed in at most ``budget`` of the episodes, and the method."""
    m = np.sort(np.asarray([x for x in maxima if np.isfinite(x)], dtype=np.float64))
    if len(m) == 0:
        raise FwError("the detector gave no score on any held-out safe episode: nothing to calibrate a threshold on")
    rank = math.ceil((len(m) + 1) * (1 - budget))
    above = float(np.nextafter(m[-1], np.inf))  # an alarm needs score >= threshold: strictly above every maximum
    if rank <= len(m):
        value = float(m[rank - 1])
        return (above if value >= m[-1] else float(np.nextafter(value, np.inf))), "empirical"
    beta = float(np.std(m, ddof=1)) * math.sqrt(6) / math.pi if len(m) > 1 else 0.0
    mu = float(np.mean(m)) - EULER * beta
    gumbel = mu - beta * math.log(-math.log(1 - budget))
    return max(gumbel, above), "gumbel"


@dataclass
class FittedDetection:
    """A study's detector after :func:`fit_detection`: what runs, its feed, its threshold and its calibration."""

    name: str
    detector: Any
    reads: str  # "streams" or "probabilities"
    tick: float
    threshold: float
    calibration: dict[str, Any] = field(default_factory=dict)
    streams: dict[str, Any] = field(default_factory=dict)  # name -> StreamPlan (its fit steps)
    encoders: dict[str, list[Any]] = field(default_factory=dict)
    dims: dict[str, int] = field(default_factory=dict)

    def feed(self) -> Feed:
        return Feed(self.streams, self.encoders, self.dims)

    @property
    def modalities(self) -> list[str]:
        return sorted({p.modality for p in self.streams.values()})

    def rows(self, episode: Episode) -> tuple[np.ndarray, np.ndarray]:
        return replay(episode, self.feed, self.tick)

    def watch(self) -> "Watch":
        return Watch(self)

    def summary(self) -> dict[str, Any]:
        """What is logged: the detector, its threshold and how it was calibrated (no per-episode arrays)."""
        cal = {k: v for k, v in self.calibration.items() if k != "maxima"}
        return {"detector": self.name, "reads": self.reads, "tick": self.tick, "threshold": self.threshold, **cal}


def _score(value: Any, name: str, t: float) -> float:
    """A detector's score of one tick, checked: a number (NaN: no score yet, as in a warm-up), else one line."""
    try:
        array = np.asarray(value, dtype=np.float64)
        if array.size != 1:
            raise ValueError(f"{array.size} values")
        return float(array.reshape(-1)[0])
    except (TypeError, ValueError) as exc:
        raise ComponentError(
            f"detector '{name}' gave {type(value).__name__} {str(value)[:40]!r} for the tick at "
            f"{t:.2f} s, not one score ({exc}); fix the detector's online() stepper"
        ) from None


class Watch:
    """The detector over one live episode: ``push`` every message, ``tick`` every tick -> (score, alarm)."""

    def __init__(self, fitted: FittedDetection):
        self.fitted = fitted
        self.feed = fitted.feed() if fitted.reads == "streams" else None
        self.stepper = fitted.detector.online()
        self.threshold = fitted.threshold
        self.onset_level = fitted.calibration.get("onset_level", fitted.threshold)
        self.times: list[float] = []
        self.scores: list[float] = []

    def push(self, msg: Message) -> None:
        if self.feed is not None:
            self.feed.push(msg)

    def tick(self, t: float, probs: np.ndarray | None = None, final: bool = False) -> tuple[float, bool]:
        if self.feed is not None:
            row = self.feed.tick(final)
        elif probs is None:
            row = None
        else:
            row = np.asarray(probs, dtype=np.float64)
        score = _score(self.stepper.push(row), self.fitted.name, t) if row is not None else float("nan")
        self.times.append(t)
        self.scores.append(score)
        return score, bool(np.isfinite(score) and score >= self.threshold)

    def onset(self) -> float | None:
        """The first tick of the run of ticks, ending now, whose scores exceed the onset level."""
        i = len(self.scores) - 1
        if i < 0 or not self.scores[i] > self.onset_level:
            return None
        while i > 0 and self.scores[i - 1] > self.onset_level:
            i -= 1
        return float(self.times[i])


def _fit_encoders(
    streams: dict[str, Any], episodes: list[Episode], base: "_Fit | None" = None, keep: bool = False
) -> "_Fit":
    """The detector's streams' fit encoders, fitted on ``episodes``; the dimension of each stream's rows.

    ``base``: a fit of the same streams on episodes that include these (every calibration fold's are a subset of
    the fit episodes). An encoder that comes out of this fit with the same state as base's, after encoders that all
    did, is the same function (a state is all a loaded encoder has): its outputs are taken from base's instead of
    computed again. ``keep``: keep each encoder's output of each episode, for later fits to take."""
    fit = _Fit({}, {}, {}, {})
    for name, plan in streams.items():
        encs = [s.make() for s in plan.fit]
        items: list[Any] = []
        for ep in episodes:
            stream = ep.streams.get(plan.modality)
            if stream is None:
                raise FwError(
                    f"detect: episode '{ep.id}' has no '{plan.modality}' stream for the detector's stream "
                    f"'{name}' (it has {', '.join(ep.streams)})"
                )
            items.append(stream)
        agree = 0 if base is None else None  # None: every encoder so far agrees with base's
        kept: list[dict[str, Any]] = []
        for i, enc in enumerate(encs):
            enc.fit(items, episodes)
            if agree is None and base is not None and _same_state(enc.state(), base.encoders[name][i].state()):
                items = [base.outputs[name][i][ep.id] for ep in episodes]
            else:
                agree = i if agree is None else agree
                items = [enc.transform(x) for x in items]
            if keep:
                kept.append({ep.id: x for ep, x in zip(episodes, items)})
        first = items[0] if isinstance(items[0], Features) else Features.from_stream(items[0])
        fit.encoders[name], fit.dims[name], fit.outputs[name] = encs, int(first.dim), kept
        fit.agree[name] = len(encs) if agree is None else agree
    return fit


@dataclass
class _Fit:
    """The detector's streams' encoders as :func:`_fit_encoders` fitted them."""

    encoders: dict[str, list[Any]]
    dims: dict[str, int]
    outputs: dict[str, list[dict[str, Any]]]  # with keep: per stream, per encoder, episode id -> its output
    agree: dict[str, int]  # per stream: how many leading encoders came out as base's (0 without a base)


def _same_state(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same_state(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.shape(a) == np.shape(b) and np.array_equal(a, b))
    return type(a) is type(b) and bool(a == b)


def _onset_index(times: np.ndarray, onset: float | None) -> int | None:
    if onset is None:
        return None
    return min(int(np.searchsorted(times, onset, side="left")), max(len(times) - 1, 0))


def fit_detection(
    plan: Any,
    classes: list[str],
    safe_class: str,
    train: list[Episode],
    seed: int = 0,
    tick: float = 0.1,
    lines: Any = None,
) -> FittedDetection:
    """The study's detector fitted on the training episodes and calibrated on held-out safe ones (module docstring)."""
    spec = plan.spec
    step = plan.detector
    reads = plan.reads
    index = {c: i for i, c in enumerate(classes)}

    def make() -> Any:
        det = step.make()
        optional(det, "bind", Detector)(list(classes), safe_class)
        return det

    if reads == "probabilities":
        det = make()
        own = optional(det, "threshold")()
        if own is None:
            raise FwError(
                f"detect: detector '{step.name}' reads the identifier's probabilities and gives no threshold "
                "of its own; fw calibrates only detectors that read the streams"
            )
        det.fit([], np.zeros(0, dtype=int), [])
        return FittedDetection(step.name, det, reads, tick, float(own), {"method": "own", "false_alarms": None})
    fit_on = step.tags.get("fit_on", "safe")
    safe = [e for e in train if e.label == safe_class]
    if len(safe) < 2:
        raise FwError(
            f"detect: the train split has {len(safe)} safe episode(s); a detector is fitted and calibrated "
            "on safe executions: give the data set more safe episodes"
        )
    fit_eps = safe if fit_on == "safe" else list(train)

    # the encoders fitted on every fit episode, and each episode's rows through them; each tick's items after each
    # encoder are recorded, so that a fold whose leading encoders come out the same starts from them
    base = _fit_encoders(plan.streams, fit_eps, keep=True)
    full = FittedDetection(
        step.name, None, reads, tick, float("nan"), streams=plan.streams, encoders=base.encoders, dims=base.dims
    )
    base_rows, records = {}, {}
    for e in fit_eps:
        feed = Feed(plan.streams, base.encoders, base.dims, record=True)
        base_rows[e.id], records[e.id] = replay(e, None, tick, feed), feed.recorded

    def featurize(eps: list[Episode], also: list[Episode]) -> tuple[FittedDetection, dict[str, Any]]:
        """The streams' fit encoders fitted on ``eps`` (never on a held-out fold: their statistics are part of the
        detector's fit), and the feed's rows of ``eps`` and ``also`` through them."""
        fold = _fit_encoders(plan.streams, eps, base)
        made = FittedDetection(
            step.name, None, reads, tick, float("nan"), streams=plan.streams, encoders=fold.encoders, dims=fold.dims
        )
        if all(fold.agree[n] == len(p.fit) for n, p in plan.streams.items()):
            return made, {e.id: base_rows[e.id] for e in eps + also}  # every encoder as base's: the same rows
        rows = {}
        for e in eps + also:
            feed = Feed(
                plan.streams,
                fold.encoders,
                fold.dims,
                inputs={n: (j, records[e.id][n]) for n, j in fold.agree.items() if j},
            )
            rows[e.id] = replay(e, None, tick, feed)
        return made, rows

    rng = np.random.default_rng([seed, 23])
    order = rng.permutation(len(safe))
    k = max(2, min(spec.folds, len(safe)))
    folds = [set(safe[i].id for i in order[f::k]) for f in range(k)]

    def fit_on_eps(eps: list[Episode], rows: dict[str, Any]) -> Any:
        det = make()
        try:
            det.fit(
                [rows[e.id][1] for e in eps],
                np.array([index[e.label] for e in eps]),
                [_onset_index(rows[e.id][0], e.onset if e.label != safe_class else None) for e in eps],
            )
        except FwError:
            raise
        except Exception as exc:  # the plugin failed: say which, in one line
            raise FwError(
                f"detect: detector '{step.name}' failed while fitting on {len(eps)} episodes: "
                f"{type(exc).__name__}: {exc}".splitlines()[0]
            ) from None
        return det

    maxima, tick_scores = [], []
    first: tuple[FittedDetection, list[float]] | None = None
    for f, held in enumerate(folds):
        if lines:
            lines.phase(f"detector '{step.name}': calibration fold {f + 1} of {k}")
        kept = [e for e in fit_eps if e.id not in held]
        made, rows = featurize(kept, [e for e in safe if e.id in held])
        det = fit_on_eps(kept, rows)
        fold_maxima = []
        for e in safe:
            if e.id in held:
                s = np.asarray(optional(det, "scores")(rows[e.id][1]), dtype=np.float64)
                finite = s[np.isfinite(s)]
                fold_maxima.append(float(finite.max()) if len(finite) else float("-inf"))
                tick_scores.extend(finite.tolist())
        maxima.extend(fold_maxima)
        if f == 0:
            made.detector = det
            first = (made, fold_maxima)
        if not step.tags.get("refit", True):  # one split: the detector fitted without fold 0, calibrated on it
            break
    assert first is not None
    if step.tags.get("refit", True):
        fitted = full
        fitted.detector = fit_on_eps(fit_eps, base_rows)
        how = "refit"
    else:  # the detector and its streams' encoders as fitted without fold 0
        fitted, maxima = first
        how = "fitted without the held-out fold"
    threshold, method = threshold_for(np.asarray(maxima), spec.false_alarms)
    onset_level = float(np.percentile(tick_scores, 95)) if tick_scores else threshold
    fitted.threshold = threshold
    fitted.calibration = {
        "method": method,
        "false_alarms": spec.false_alarms,
        "folds": k,
        "detector_fit": how,
        "held_out_episodes": len(maxima),
        "onset_level": min(onset_level, threshold),
        "maxima": [round(m, 6) for m in maxima],
        # on the very episodes the threshold was chosen on: at most the budget by construction
        "calibration_alarm_share": float(np.mean(np.asarray(maxima) >= threshold)),
    }
    needed = math.ceil(1 / spec.false_alarms) - 1
    if len(maxima) < needed:
        fitted.calibration["note"] = (
            f"{len(maxima)} held-out safe episodes, fewer than the {needed} a "
            f"{spec.false_alarms:g} budget needs for a rank quantile: the threshold is a "
            "Gumbel extrapolation, the budget is not verified on this data"
        )
        if lines:
            lines.phase(f"detector '{step.name}': {fitted.calibration['note']}")
    return fitted


def scores_of(fitted: FittedDetection, episodes: Iterable[Episode]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each episode's tick times and scores, offline (what the monitor's ticks would give)."""
    out = []
    for ep in episodes:
        times, rows = fitted.rows(ep)
        out.append((times, np.asarray(optional(fitted.detector, "scores")(rows), dtype=np.float64)))
    return out
