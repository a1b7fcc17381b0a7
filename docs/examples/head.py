"""Two heads: a fit head (scikit-learn style, on fixed features) and a neural head (a torch module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field
from torch import nn

from fw.framework.contract import Config, hookimpl


class CentroidConfig(Config):
    temperature: float = Field(1.0, gt=0, description="softmax temperature over minus the distances")


class Centroid:
    """Nearest class centroid of the episode vectors (a FitHead: fit, predict_proba, save, load)."""

    def __init__(self, config: CentroidConfig):
        self.config = config
        self.centroids = np.zeros((0, 0), np.float32)
        self.n_classes = 0

    def bind(self, classes, safe_class):
        """Optional: the data set's classes, so that a class missing from the train split still gets a column."""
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
        np.save(folder / "centroids.npy", self.centroids)  # no pickles

    def load(self, folder: Path):
        self.centroids = np.load(folder / "centroids.npy", allow_pickle=False)


class LinearHeadConfig(Config):
    dropout: float = Field(0.2, ge=0, lt=1, description="dropout before the linear layer")


class _Linear(nn.Module):
    def __init__(self, in_dim: int, n_classes: int, steps: bool, dropout: float):
        super().__init__()
        self.steps = steps
        self.drop, self.linear = nn.Dropout(dropout), nn.Linear(in_dim, n_classes)

    def forward(self, x, mask):
        """x: B x T x D (mask B x T) or B x D (mask None) -> logits B x T x C (steps) or B x C."""
        if x.ndim == 3 and not self.steps:  # a sequence into an episode label: the mean of the real steps
            m = mask.to(x.dtype)[:, :, None]
            x = (x * m).sum(dim=1) / m.sum(dim=1).clamp(min=1)
        return self.linear(self.drop(x))


class LinearHead:
    """One linear layer: per step (for decision: majority-vote) or per episode (a NeuralHead: build)."""

    def __init__(self, config: LinearHeadConfig):
        self.config = config

    def build(self, in_dim, n_classes, steps):
        return _Linear(in_dim, n_classes, steps, self.config.dropout)


@hookimpl
def fw_register(registry):
    registry.add(
        "head",
        "my-centroid",
        Centroid,
        config=CentroidConfig,
        tags={"input": "vector", "steps": False, "trainer": "fit"},
    )
    registry.add(
        "head",
        "my-linear",
        LinearHead,
        config=LinearHeadConfig,
        tags={"input": "any", "steps": True, "trainer": "lightning"},
    )
