"""Encoders for numeric signals (force/torque, gripper readings, any table stream)."""

from __future__ import annotations

from typing import Any

import numpy as np

from fw.framework.contract import Features
from fw.framework.episodes import settled, settled_index
from fw.framework.errors import CompositionError, DataError
from fw.framework.steppers import RowwiseEncoder, StatelessRowwise
from fw.plugins.encoders.signal_plugin import ChannelsConfig, DeltaConfig, PcaConfig, PoolConfig, StandardizeConfig


class Channels(StatelessRowwise):
    """Some named columns of a table stream (e.g. the gripper's opening and force, as in CLUE-AI)."""

    def __init__(self, config: ChannelsConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"names": ["opening", "force"]}

    def transform(self, stream: Any) -> Features:
        columns = list(getattr(stream, "columns", None) or [])
        missing = [n for n in self.config.names if n not in columns]
        if missing:
            raise DataError(
                f"the '{stream.modality}' stream has no column {missing[0]!r}; it has "
                f"{', '.join(columns) or 'no named columns'}"
            )
        f = Features.from_stream(stream)
        return Features(f.values[:, [columns.index(n) for n in self.config.names]], f.times, "sequence")


def _flat(values: np.ndarray) -> np.ndarray:
    """Steps x (everything else flattened), for 0 steps too."""
    return values.reshape(len(values), int(np.prod(values.shape[1:], dtype=np.int64)))


def _features(item: Any) -> Features:
    """What an encoder here takes: Features from the encoder before it, or a numeric stream as it is."""
    return item if isinstance(item, Features) else Features.from_stream(item)


class Standardize:
    """Per-channel (or per-feature, on vectors) z-score with the mean and std of the train split."""

    def __init__(self, config: StandardizeConfig):
        self.config = config
        self.mean: np.ndarray | None = None
        self.std: np.ndarray | None = None

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        feats = [_features(x) for x in inputs]
        stacked = np.concatenate([f.values.reshape(-1, f.dim) for f in feats])
        self.mean = stacked.mean(axis=0)
        self.std = stacked.std(axis=0) + self.config.eps

    def transform(self, item: Any) -> Features:
        f = _features(item)
        return Features(((f.values - self.mean) / self.std).astype(np.float32), f.times, f.kind)

    def online(self) -> RowwiseEncoder:
        return RowwiseEncoder(self)

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean, "std": self.std}

    def load_state(self, state: dict[str, Any]) -> None:
        self.mean, self.std = state["mean"], state["std"]


class Pca:
    """Each row projected on the principal components of the train split's rows: a wide per-step vector made short.

    A wide per-step vector (frame CNN cells and their change: 10 240 numbers at 2 x 2 cells) becomes a short one, and
    the LSTM after it has 256 inputs per step instead of 10 240 (40 times fewer input weights; an epoch on the 249 set
    8 s instead of 35)."""

    def __init__(self, config: PcaConfig):
        self.config = config
        self.mean: np.ndarray | None = None
        self.components: np.ndarray | None = None
        self.scale: np.ndarray | None = None

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"components": 2}

    @staticmethod
    def _rows(item: Any) -> tuple[Features, np.ndarray]:
        """The features and their rows: one per step of a sequence, the one row of a vector."""
        f = _features(item)
        v = np.asarray(f.values, np.float32)
        return f, v.reshape(1, -1) if f.kind == "vector" else _flat(v)

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        from sklearn.decomposition import PCA

        rows = np.concatenate([self._rows(x)[1] for x in inputs])
        if len(rows) < 2:
            raise DataError(f"pca needs at least 2 rows in the train split to find components; it has {len(rows)}")
        if not np.isfinite(rows).all():
            bad = int((~np.isfinite(rows)).sum())
            raise DataError(
                f"pca: {bad} of the train split's feature values are NaN or infinite; they come from "
                "the episodes or the encoder before pca (`fw data check` shows bad episodes)"
            )
        k = min(self.config.components, len(rows) - 1, rows.shape[1])
        solver = "randomized" if k < 0.8 * min(rows.shape) else "full"
        pca = PCA(n_components=k, svd_solver=solver, random_state=0).fit(rows)
        self.mean = pca.mean_.astype(np.float32)
        self.components = pca.components_.astype(np.float32)
        spread = np.sqrt(pca.explained_variance_)
        # a component without spread on the train split (rows fewer or flatter than asked for) is not blown up
        self.scale = (
            np.where(spread > 1e-6 * spread.max(), spread, 1.0).astype(np.float32)
            if self.config.whiten
            else np.ones(k, np.float32)
        )

    def transform(self, item: Any) -> Features:
        f, v = self._rows(item)
        if v.shape[1] != len(self.mean):
            raise DataError(f"pca was fit on {len(self.mean)} features per row; this stream gives {v.shape[1]}")
        out = ((v - self.mean) @ self.components.T / self.scale).astype(np.float32)
        return Features(out[0] if f.kind == "vector" else out, f.times, f.kind)

    def online(self) -> RowwiseEncoder:
        return RowwiseEncoder(self)

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean, "components": self.components, "scale": self.scale}

    def load_state(self, state: dict[str, Any]) -> None:
        self.mean, self.components, self.scale = state["mean"], state["components"], state["scale"]


class Pool:
    """Summary statistics of every channel over the sequence: one vector per episode."""

    def __init__(self, config: PoolConfig):
        self.config = config

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        """Nothing to learn: the statistics are fixed."""

    def transform(self, item: Any) -> Features:
        f = _features(item)
        v = _flat(f.values)
        if not len(v):
            raise DataError("pool: a sequence of no steps has no statistics (an empty stream in this episode?)")
        t = np.arange(len(v)) if f.times is None else f.times - f.times[0]
        parts = {
            "mean": lambda: v.mean(0),
            "std": lambda: v.std(0),
            "min": lambda: v.min(0),
            "max": lambda: v.max(0),
            "first": lambda: v[0],
            "last": lambda: v[-1],
            "slope": lambda: np.polyfit(t, v, 1)[0] if len(v) > 1 else np.zeros(v.shape[1]),
            "median": lambda: np.median(v, 0),
            "q25": lambda: np.quantile(v, 0.25, axis=0),
            "q75": lambda: np.quantile(v, 0.75, axis=0),
            "abs_max": lambda: np.abs(v).max(0),
            "variation": lambda: np.abs(np.diff(v, axis=0)).sum(0),
            "diff_std": lambda: np.diff(v, axis=0).std(0) if len(v) > 1 else np.zeros(v.shape[1]),
            # a channel holding NaN has no extreme: NaN, which the pipeline's finite check then names
            "argmax": lambda: np.where(np.isnan(v).any(0), np.nan, np.asarray(t, np.float64)[v.argmax(0)]),
            "argmin": lambda: np.where(np.isnan(v).any(0), np.nan, np.asarray(t, np.float64)[v.argmin(0)]),
        }
        return Features.vector(np.concatenate([parts[s]() for s in self.config.stats]))

    def online(self) -> "RunningPool":
        return RunningPool(self.config.stats)

    def state(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Stateless."""


class RunningPool:
    """Pool online: running sums, extremes, first and last row, so a push costs the new rows only (the quartiles
    and the median keep every row seen: they cannot be updated from sums)."""

    QUANTILES = {"median": 0.5, "q25": 0.25, "q75": 0.75}

    def __init__(self, stats: list[str]):
        self.stats = stats
        self.n = 0
        self.t0: float | None = None
        self.sums: dict[str, np.ndarray] = {}
        self.rows: list[np.ndarray] | None = [] if set(stats) & set(self.QUANTILES) else None

    def push(self, item: Any) -> Features | None:
        f = _features(item)
        v = _flat(np.asarray(f.values, np.float64))
        if len(v) == 0:
            return None
        t = np.arange(self.n, self.n + len(v), dtype=np.float64) if f.times is None else np.asarray(f.times, np.float64)
        if self.t0 is None:
            self.t0 = float(t[0])
            z = np.zeros(v.shape[1])
            self.sums = {
                "v": z.copy(),
                "vv": z.copy(),
                "tv": z.copy(),
                "min": v[0].copy(),
                "max": v[0].copy(),
                "first": v[0].copy(),
                "t": np.zeros(1),
                "tt": np.zeros(1),
                "absmax": np.zeros(v.shape[1]),
                "argmax": np.full(v.shape[1], t[0] - self.t0),
                "argmin": np.full(v.shape[1], t[0] - self.t0),
                "dabs": z.copy(),
                "d": z.copy(),
                "dd": z.copy(),
                "nan": np.zeros(v.shape[1], bool),
            }
        t = t - self.t0
        s = self.sums
        if self.n:  # the change from the last row of the previous push to this push's first counts too
            d = np.diff(np.concatenate([s["last"][None], v]), axis=0)
        else:
            d = np.diff(v, axis=0)
        s["dabs"] += np.abs(d).sum(0)
        s["d"] += d.sum(0)
        s["dd"] += (d * d).sum(0)
        s["absmax"] = np.maximum(s["absmax"], np.abs(v).max(0))
        i_max, i_min = v.argmax(0), v.argmin(0)  # the first of equal values, as np.argmax over the whole sequence
        cols = np.arange(v.shape[1])
        s["argmax"] = np.where(v[i_max, cols] > s["max"], t[i_max], s["argmax"])
        s["argmin"] = np.where(v[i_min, cols] < s["min"], t[i_min], s["argmin"])
        s["nan"] |= np.isnan(v).any(0)
        if self.rows is not None:
            self.rows.append(v.copy())
        s["v"] += v.sum(0)
        s["vv"] += (v * v).sum(0)
        s["tv"] += (t[:, None] * v).sum(0)
        s["t"] += t.sum()
        s["tt"] += (t * t).sum()
        s["min"] = np.minimum(s["min"], v.min(0))
        s["max"] = np.maximum(s["max"], v.max(0))
        s["last"] = v[-1].copy()
        self.n += len(v)
        n = self.n
        mean = s["v"] / n
        denom = n * s["tt"][0] - s["t"][0] ** 2
        parts = {
            "mean": mean,
            "std": np.sqrt(np.maximum(s["vv"] / n - mean * mean, 0.0)),
            "min": s["min"],
            "max": s["max"],
            "first": s["first"],
            "last": s["last"],
            "slope": (n * s["tv"] - s["t"][0] * s["v"]) / denom if n > 1 and denom > 0 else np.zeros(len(mean)),
            "abs_max": s["absmax"],
            "variation": s["dabs"],
            "diff_std": (
                np.sqrt(np.maximum(s["dd"] / (n - 1) - (s["d"] / (n - 1)) ** 2, 0.0)) if n > 1 else np.zeros(len(mean))
            ),
            "argmax": np.where(s["nan"], np.nan, s["argmax"]),
            "argmin": np.where(s["nan"], np.nan, s["argmin"]),
        }
        if self.rows is not None:
            wanted = [k for k in self.QUANTILES if k in self.stats]
            values = np.quantile(np.concatenate(self.rows), [self.QUANTILES[k] for k in wanted], axis=0)
            parts.update(dict(zip(wanted, values)))
        return Features.vector(np.concatenate([parts[k] for k in self.stats]))

    def finish(self) -> Features | None:
        return None


class Delta:
    """Each step's features and their change since the reference step (the first, or the one after_s seconds in).

    The change since the first step (or the first ``after_s`` into the stream) is what moved, appeared or vanished
    in the scene since the task began (a moved object and a removed one differ there, not in one frame).

    With ``cells: N`` the change is taken cell by cell and summarised per channel by its largest and smallest value
    over the cells (where it happened is dropped): an object slid to another place raises its features in one cell
    and lowers them in another, a removed one only lowers them; the step gets 3 x channels values instead of the
    2 x N x channels of the cells and their change."""

    def __init__(self, config: DeltaConfig):
        self.config = config

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        """Nothing to learn."""

    def _width(self, width: int) -> int:
        n = self.config.cells
        if n is None:
            return width * (2 if self.config.keep else 1)
        if width % n:
            raise CompositionError(
                f"delta: cells: {n} needs steps of channels x {n} cells, but a step has {width} "
                f"values (not a multiple of {n}); set cells to the frame CNN's grid squared"
            )
        return width // n * (3 if self.config.keep else 2)

    def _rows(self, v: np.ndarray, first: np.ndarray) -> np.ndarray:
        n = self.config.cells
        if n is None:
            change = v - first[None]
            return np.concatenate([v, change], axis=1) if self.config.keep else change
        self._width(v.shape[1])
        cells = v.reshape(len(v), -1, n)
        change = cells - first.reshape(1, -1, n)
        parts = [cells.mean(axis=2)] if self.config.keep else []
        return np.concatenate(parts + [change.max(axis=2), change.min(axis=2)], axis=1)

    def reference(self, times: np.ndarray) -> int:
        """The index of the reference step: the first at least ``after_s`` after the first (else the last)."""
        return settled_index(times, self.config.after_s)

    def transform(self, item: Any) -> Features:
        f = _features(item)
        v = _flat(f.values)
        if not len(v):
            return Features(np.zeros((0, self._width(v.shape[1])), np.float32), f.times, "sequence")
        return Features(self._rows(v, v[self.reference(f.times)]).astype(np.float32), f.times, "sequence")

    def online(self) -> "RunningDelta":
        return RunningDelta(self)

    def state(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Stateless."""


class RunningDelta:
    """Delta online: the reference row is remembered, every new row is answered at once (with ``after_s``, the rows
    before the reference wait for it)."""

    def __init__(self, encoder: Delta):
        self.encoder, self.first = encoder, None
        self.t0: float | None = None
        self.waiting: list[tuple[np.ndarray, np.ndarray]] = []

    def push(self, item: Any) -> Features | None:
        f = _features(item)
        v = _flat(f.values)
        if not len(v):
            return None
        times = np.asarray(f.times, dtype=np.float64)
        if self.t0 is None:
            self.t0 = float(times[0])
        if self.first is None:
            ready = np.flatnonzero(settled(times, self.t0, self.encoder.config.after_s))
            if not len(ready):
                self.waiting.append((v, times))
                return None
            self.first = v[ready[0]].copy()
            if self.waiting:
                v = np.concatenate([w for w, _ in self.waiting] + [v])
                times = np.concatenate([t for _, t in self.waiting] + [times])
                self.waiting = []
        return Features(self.encoder._rows(v, self.first).astype(np.float32), times, "sequence")

    def finish(self) -> Features | None:
        if self.first is None and self.waiting:  # the stream ended before the reference: the last row is it
            v = np.concatenate([w for w, _ in self.waiting])
            times = np.concatenate([t for _, t in self.waiting])
            self.first, self.waiting = v[-1].copy(), []
            return Features(self.encoder._rows(v, self.first).astype(np.float32), times, "sequence")
        return None
