"""A tiny out-of-tree fw plugin: an encoder, a head and a fusion, registered through the `fw` entry-point group.

The tests expose it as an installed distribution (a .dist-info folder with entry_points.txt
on sys.path), exactly what `pip install` of a third-party package leaves behind; they run
`fw plugins --check` over it (fw.framework.testing, the conformance suite).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from fw.framework.contract import Features, hookimpl


class ScaleConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    factor: float = Field(0.5, gt=0)


class Scale:
    """Multiply every channel by a constant factor."""

    def __init__(self, config: ScaleConfig):
        self.config = config

    def fit(self, inputs, episodes):
        """Nothing to learn."""

    def transform(self, item):
        f = item if isinstance(item, Features) else Features.from_stream(item)
        return Features(f.values * self.config.factor, f.times, f.kind)

    def state(self):
        return {}

    def load_state(self, state):
        """Stateless."""


class CentroidConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    temperature: float = Field(1.0, gt=0)


class Centroid:
    """Nearest class centroid of the episode vectors; probabilities from a softmax over minus the distances."""

    def __init__(self, config: CentroidConfig):
        self.config = config
        self.centroids = np.zeros((0, 0), np.float32)
        self.n_classes = 0

    def bind(self, classes, safe_class):
        """Optional: the data set's classes (a class missing from the train split still gets a column)."""
        self.n_classes = len(classes)

    def fit(self, X, y, y_steps):
        values = np.stack([f.values for f in X])
        far = np.full(values.shape[1], 1e6, np.float32)  # a class without train episodes is never the nearest
        self.centroids = np.stack(
            [values[y == c].mean(0) if np.any(y == c) else far for c in range(max(self.n_classes, int(y.max()) + 1))]
        ).astype(np.float32)

    def predict_proba(self, X):
        d = np.linalg.norm(np.stack([f.values for f in X])[:, None] - self.centroids[None], axis=-1)
        logits = -d / self.config.temperature
        e = np.exp(logits - logits.max(1, keepdims=True))
        return e / e.sum(1, keepdims=True)

    def save(self, folder: Path):
        np.save(folder / "centroids.npy", self.centroids)

    def load(self, folder: Path):
        self.centroids = np.load(folder / "centroids.npy", allow_pickle=False)


class GatedConcatConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Gates(nn.Module):
    def __init__(self, in_dims: dict[str, int]):
        super().__init__()
        self.order = list(in_dims)
        self.gates = nn.Parameter(torch.zeros(len(self.order)))
        self.out_dim = sum(in_dims.values())

    def forward(self, vectors):
        weights = torch.sigmoid(self.gates)
        return torch.cat([vectors[n] * weights[i] for i, n in enumerate(self.order)], dim=-1)


class GatedConcat:
    """Stream vectors side by side, each scaled by a learnt gate (fixed features: plain concatenation)."""

    def __init__(self, config: GatedConcatConfig):
        self.config = config

    def combine(self, features):
        return Features.vector(np.concatenate([features[n].values for n in features]))

    def build(self, in_dims):
        return _Gates(in_dims)


@hookimpl
def fw_register(registry):
    registry.add(
        "encoder",
        "extra-scale",
        Scale,
        config=ScaleConfig,
        tags={"input": "sequence", "output": "sequence", "trainer": "fit"},
    )
    registry.add(
        "head",
        "extra-centroid",
        Centroid,
        config=CentroidConfig,
        tags={"input": "vector", "steps": False, "trainer": "fit"},
    )
    registry.add(
        "fusion",
        "extra-gated-concat",
        GatedConcat,
        config=GatedConcatConfig,
        tags={"input": "vector", "output": "vector", "trainer": "lightning"},
    )
