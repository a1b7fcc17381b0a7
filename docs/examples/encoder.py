"""Two encoders: a fit encoder (numpy, fitted on the train split) and a trainable one (a torch module).

Registered through the `fw` entry-point group of your package (see the how-to guide "Write an encoder").
"""

from __future__ import annotations

import numpy as np
import torch
from pydantic import Field
from torch import nn

from fw.framework.contract import Config, Features, hookimpl


class CenterConfig(Config):  # strict (extra="forbid"): a misspelt option is an error
    scale: float = Field(1.0, gt=0, description="multiply the centred channels by this factor")


class Center:
    """Subtract every channel's mean over the train split (a FitEncoder: fit, transform, state, load_state)."""

    def __init__(self, config: CenterConfig):
        self.config = config
        self.mean = np.zeros(0, np.float32)

    def fit(self, inputs, episodes):
        """Learn from the train split: ``inputs`` are this stream's items (raw streams or Features)."""
        rows = np.concatenate([self._features(item).values for item in inputs])
        self.mean = rows.mean(axis=0).astype(np.float32)

    def transform(self, item):
        f = self._features(item)
        return Features((f.values - self.mean) * self.config.scale, f.times, f.kind)

    def state(self):
        return {"mean": self.mean}  # numpy arrays and JSON values: saved without pickles

    def load_state(self, state):
        self.mean = np.asarray(state["mean"], dtype=np.float32)

    @staticmethod
    def _features(item) -> Features:
        return item if isinstance(item, Features) else Features.from_stream(item)


class LinearPoolConfig(Config):
    out: int = Field(16, ge=1, description="the size of the episode vector")


class _LinearPool(nn.Module):
    def __init__(self, in_dim: int, out: int):
        super().__init__()
        self.linear = nn.Linear(in_dim, out)
        self.out_dim = out  # what fw builds the next module on

    def forward(self, x, mask):
        """x: B x T x D, mask: B x T (True on real steps) -> B x out; padded steps must not count."""
        h = torch.relu(self.linear(x))
        m = mask.to(h.dtype)[:, :, None]
        return (h * m).sum(dim=1) / m.sum(dim=1).clamp(min=1)


class LinearPool:
    """A linear layer on every step, averaged over the real steps (a TrainableEncoder: build)."""

    def __init__(self, config: LinearPoolConfig):
        self.config = config

    def build(self, in_dim):
        return _LinearPool(in_dim, self.config.out)


@hookimpl
def fw_register(registry):
    registry.add(
        "encoder",
        "my-center",
        Center,
        config=CenterConfig,
        tags={"input": "sequence", "output": "sequence", "trainer": "fit"},
    )
    registry.add(
        "encoder",
        "my-linear-pool",
        LinearPool,
        config=LinearPoolConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
    )
