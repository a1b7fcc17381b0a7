"""A fusion: stream vectors side by side, each scaled by a learnt gate (a ModuleFusion: combine and build)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from fw.framework.contract import Config, Features, hookimpl


class GatedConcatConfig(Config):
    pass


class _Gates(nn.Module):
    def __init__(self, in_dims: dict[str, int]):
        super().__init__()
        self.order = list(in_dims)
        self.gates = nn.Parameter(torch.zeros(len(self.order)))
        self.out_dim = sum(in_dims.values())  # the head is built on it

    def forward(self, vectors):
        """vectors: stream name -> B x D -> B x out_dim."""
        weights = torch.sigmoid(self.gates)
        return torch.cat([vectors[n] * weights[i] for i, n in enumerate(self.order)], dim=-1)


class GatedConcat:
    """Stream vectors side by side, each scaled by a learnt gate (fixed features: plain concatenation)."""

    def __init__(self, config: GatedConcatConfig):
        self.config = config

    def combine(self, features):
        """Fixed features (every stream fit-encoded to a vector), one episode at a time."""
        return Features.vector(np.concatenate([features[n].values for n in features]))

    def build(self, in_dims):
        return _Gates(in_dims)


@hookimpl
def fw_register(registry):
    registry.add(
        "fusion",
        "my-gated-concat",
        GatedConcat,
        config=GatedConcatConfig,
        tags={"input": "vector", "output": "vector", "trainer": "lightning"},
    )
