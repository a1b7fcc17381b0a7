"""A tiny out-of-tree fw detector: Page's CUSUM (Biometrika 1954) of the rows' distance from the normal executions'
mean, registered through the `fw` entry-point group; the tests run `fw plugins --check` over it."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fw.framework.contract import hookimpl


class CusumConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    slack: float = Field(1.0, ge=0, description="the drift a normal execution may show per tick (in stds)")


class _Step:
    def __init__(self, owner: "Cusum"):
        self.owner, self.s = owner, 0.0

    def push(self, row):
        z = (np.asarray(row, dtype=float) - self.owner.mean) / self.owner.std
        self.s = max(0.0, self.s + float(np.sqrt((z * z).mean())) - self.owner.config.slack)
        return self.s


class Cusum:
    def __init__(self, config: CusumConfig):
        self.config = config
        self.mean = self.std = None
        self.safe = None

    def bind(self, classes, safe_class):
        self.safe = classes.index(safe_class)

    def fit(self, X, y, onsets):
        rows = np.concatenate([x for x, label in zip(X, y) if label == self.safe])
        self.mean, self.std = rows.mean(axis=0), np.maximum(rows.std(axis=0), 1e-3)

    def online(self):
        return _Step(self)

    def state(self):
        return {"mean": self.mean, "std": self.std, "safe": self.safe}

    def load_state(self, state):
        self.mean, self.std, self.safe = np.asarray(state["mean"]), np.asarray(state["std"]), state["safe"]


@hookimpl
def fw_register(registry):
    registry.add("detector", "extra-cusum", Cusum, config=CusumConfig, tags={"input": "streams", "fit_on": "safe"})
