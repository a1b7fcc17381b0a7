"""A detector: Page's CUSUM (Biometrika 1954) of each tick's distance from the normal executions' mean."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl


class CusumConfig(Config):
    slack: float = Field(1.0, ge=0, description="the drift a normal execution may show per tick (in stds)")


class _Step:
    """The stepper ``online()`` gives: one row in, one score out, at a cost that does not grow."""

    def __init__(self, owner: "Cusum"):
        self.owner, self.s = owner, 0.0

    def push(self, row):
        z = (np.asarray(row, dtype=float) - self.owner.mean) / self.owner.std
        self.s = max(0.0, self.s + float(np.sqrt((z * z).mean())) - self.owner.config.slack)
        return self.s


class Cusum:
    """CUSUM of the rows' distance from the safe executions' mean (fitted on safe executions only)."""

    def __init__(self, config: CusumConfig):
        self.config = config
        self.mean = self.std = np.zeros(0)
        self.safe = 0

    def bind(self, classes, safe_class):
        self.safe = classes.index(safe_class)

    def fit(self, X, y, onsets):
        """X: every training episode's rows (T x D, a row per tick); y: their classes; onsets: the onset's tick."""
        rows = np.concatenate([x for x, label in zip(X, y) if label == self.safe])
        self.mean, self.std = rows.mean(axis=0), np.maximum(rows.std(axis=0), 1e-3)

    def online(self):
        return _Step(self)

    def state(self):
        return {"mean": self.mean, "std": self.std, "safe": self.safe}

    def load_state(self, state):
        self.mean, self.std, self.safe = np.asarray(state["mean"]), np.asarray(state["std"]), int(state["safe"])


@hookimpl
def fw_register(registry):
    registry.add("detector", "my-cusum", Cusum, config=CusumConfig, tags={"input": "streams", "fit_on": "safe"})
