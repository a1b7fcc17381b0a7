"""``phase-knn``: a causal change score of the streams against the safe executions at the same phase of the task.

Normal executions of a task pass through the same states at about the same time. For each tick fw keeps the rows of
the fit executions (safe episodes, and anomalous ones up to their onset) that lie within ``tolerance`` ticks of
the tick's time in the episode; the tick's distance is the distance (features scaled as in the fit rows, root mean
square over the features) from its row to the nearest of them — the nearest-neighbour novelty score of Knorr and Ng
(VLDB 1998) restricted to the same phase, as in the phase-dependent models of execution monitoring (Park et al.,
ICRA 2016; Rodriguez et al., "Failure detection in assembly", ICRA 2010, compare a running execution with successful
ones at the same point of the task). Anomalies here persist (a moved object stays moved, spilt content stays
spilt), one tick's reading may be noise: the score is the smallest distance of the last ``smooth`` ticks. Its cost
per tick does not grow with the episode: the references within the tolerance of one tick.

Reads the detector's streams (by default each of the study's streams up to its first vector or trained encoder)."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl

from .scaling import Scaler, safe_rows


class PhaseKnnConfig(Config):
    tolerance: int = Field(
        10,
        ge=0,
        le=10000,
        description="how many ticks a normal execution's row may lie from "
        "the tick to count as the same phase (10: 1 s at 0.1 s)",
    )
    smooth: int = Field(3, ge=1, le=100, description="the score is the smallest distance of the last N ticks")
    min_std: float = Field(0.05, gt=0, description="smallest scale of a feature")
    max_rows: int = Field(20000, ge=100, description="rows kept of the normal executions (evenly thinned beyond)")


class _Stepper:
    def __init__(self, owner: "PhaseKnn"):
        self.owner, self.k = owner, 0
        self.recent: deque[float] = deque(maxlen=owner.config.smooth)

    def push(self, row: np.ndarray) -> float:
        self.recent.append(self.owner.distance(self.k, row))
        self.k += 1
        return min(self.recent)


class PhaseKnn:
    """A causal change score: the distance to the nearest safe execution at the same phase of the task."""

    def __init__(self, config: PhaseKnnConfig):
        self.config = config
        self.scaler = Scaler(config.min_std)
        self.safe: int | None = None
        self.rows: np.ndarray | None = None  # N x D scaled reference rows, sorted by tick index
        self.index: np.ndarray | None = None  # N: their tick index in their episode

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.safe = classes.index(safe_class) if safe_class in classes else None

    def fit(self, X: list[np.ndarray], y: np.ndarray, onsets: list[int | None]) -> None:
        rows = safe_rows(X, y, onsets, self.safe)
        self.scaler.fit(rows)
        z = np.concatenate([self.scaler(r) for r in rows])
        idx = np.concatenate([np.arange(len(r)) for r in rows])
        if len(z) > self.config.max_rows:
            keep = np.linspace(0, len(z) - 1, self.config.max_rows).round().astype(int)
            z, idx = z[keep], idx[keep]
        order = np.argsort(idx, kind="stable")
        self.rows, self.index = z[order], idx[order]

    def distance(self, k: int, row: np.ndarray) -> float:
        if self.rows is None or self.index is None:
            raise RuntimeError("phase-knn is not fitted")
        w = self.config.tolerance
        lo, hi = np.searchsorted(self.index, k - w, "left"), np.searchsorted(self.index, k + w, "right")
        if hi <= lo:  # longer than every normal execution: the last phase they reached
            lo = np.searchsorted(self.index, self.index[-1] - w, "left")
            hi = len(self.index)
        d = self.rows[lo:hi] - self.scaler(row)[None, :]
        return float(np.sqrt((d * d).mean(axis=1).min()))

    def online(self) -> _Stepper:
        return _Stepper(self)

    def state(self) -> dict[str, Any]:
        return {**self.scaler.state(), "rows": self.rows, "index": self.index, "safe": self.safe}

    def load_state(self, state: dict[str, Any]) -> None:
        self.scaler.load_state(state)
        self.rows, self.index = np.asarray(state["rows"]), np.asarray(state["index"])
        self.safe = state.get("safe")


@hookimpl
def fw_register(registry):
    registry.add("detector", "phase-knn", PhaseKnn, config=PhaseKnnConfig, tags={"input": "streams", "fit_on": "all"})
