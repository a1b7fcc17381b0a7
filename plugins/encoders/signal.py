"""Encoders for numeric signals (force/torque, gripper readings, any table stream)."""
from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fw.framework.components import Features
from fw.framework.hookspecs import hookimpl


class StandardizeConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    eps: float = Field(1e-6, gt=0)


class Standardize:
    """Per-channel (or per-feature, on vectors) z-score with the mean and std of the train split."""

    def __init__(self, config: StandardizeConfig):
        self.config = config
        self.mean: np.ndarray | None = None
        self.std: np.ndarray | None = None

    def _values(self, item: Any) -> Features:
        return item if isinstance(item, Features) else Features.from_stream(item)

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        feats = [self._values(x) for x in inputs]
        stacked = np.concatenate([f.values.reshape(-1, f.dim) for f in feats])
        self.mean = stacked.mean(axis=0)
        self.std = stacked.std(axis=0) + self.config.eps

    def transform(self, item: Any) -> Features:
        f = self._values(item)
        return Features(((f.values - self.mean) / self.std).astype(np.float32), f.times, f.kind)

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean, "std": self.std}

    def load_state(self, state: dict[str, Any]) -> None:
        self.mean, self.std = state["mean"], state["std"]


class PoolConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    stats: list[Literal["mean", "std", "min", "max", "first", "last", "slope"]] = Field(
        default_factory=lambda: ["mean", "std", "min", "max", "last"])


class Pool:
    """Summary statistics of every channel over the sequence: one vector per episode."""

    def __init__(self, config: PoolConfig):
        self.config = config

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        """Nothing to learn: the statistics are fixed."""

    def transform(self, item: Any) -> Features:
        f = item if isinstance(item, Features) else Features.from_stream(item)
        v = f.values.reshape(len(f.values), -1)
        t = np.arange(len(v)) if f.times is None else f.times - f.times[0]
        parts = {
            "mean": lambda: v.mean(0), "std": lambda: v.std(0), "min": lambda: v.min(0), "max": lambda: v.max(0),
            "first": lambda: v[0], "last": lambda: v[-1],
            "slope": lambda: np.polyfit(t, v, 1)[0] if len(v) > 1 else np.zeros(v.shape[1]),
        }
        return Features.vector(np.concatenate([parts[s]() for s in self.config.stats]))

    def state(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Stateless."""


@hookimpl
def fw_register(registry):
    registry.add("encoder", "standardize", Standardize, config=StandardizeConfig,
                 tags={"input": "any", "output": "same", "trainer": "fit"})
    registry.add("encoder", "pool", Pool, config=PoolConfig,
                 tags={"input": "sequence", "output": "vector", "trainer": "fit", "frozen": True})
