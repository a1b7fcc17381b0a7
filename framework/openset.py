"""Unknown anomalies (thesis §7.2, first open problem): how far an episode is from every class the head knows.

Four scores, each higher for an episode less like the training classes:

- ``msp``: 1 - the maximum softmax probability (the baseline of Hendrycks & Gimpel, 2017);
- ``energy``: -logsumexp of the logits (Liu et al., 2020);
- ``mahalanobis``: the smallest Mahalanobis distance to a class mean in the head's feature space, one shared
  (Ledoit-Wolf shrunk) covariance (Lee et al., 2018);
- ``knn``: the distance to the k-th nearest training episode in that space (Sun et al., 2022), every feature
  standardised by the training split (not scaled to unit length, as Sun et al. do with a network's penultimate
  layer: fw's default space, the fused features, keeps class information in their magnitude).

The head's feature space is what its last layer reads (the contract's ``embedding`` of neural heads and ``embed``
of fit heads; by default the fused features). The detector is fitted on the training split, and its thresholds are
the ``protocol.unknown_quantile`` of each score over the training episodes (for kNN each episode's own point is
left out), so fw predict and fw monitor can say "unknown anomaly".
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

SCORES = ("msp", "energy", "mahalanobis", "knn")
UNKNOWN = "unknown anomaly"
FILE = "unknown.npz"


def softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax of N x C logits (shifted by each row's largest)."""
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _logsumexp(logits: np.ndarray) -> np.ndarray:
    m = logits.max(axis=1)
    return m + np.log(np.exp(logits - m[:, None]).sum(axis=1))


class UnknownDetector:
    """Fitted on the training split's logits, embeddings and classes; scores any episodes."""

    def __init__(self, chosen: str = "msp", quantile: float = 0.95, k: int = 5):
        self.chosen, self.quantile, self.k = chosen, quantile, k
        self.means = np.zeros((0, 0))
        self.precision = np.zeros((0, 0))
        self.bank = np.zeros((0, 0))
        self.centre, self.scale = np.zeros(0), np.ones(0)
        self.thresholds: dict[str, float] = {}

    def fit(self, logits: np.ndarray, embeddings: np.ndarray, y: np.ndarray) -> "UnknownDetector":
        from sklearn.covariance import LedoitWolf

        e = np.asarray(embeddings, dtype=np.float64)
        y = np.asarray(y)
        classes = np.unique(y)
        self.means = np.stack([e[y == c].mean(axis=0) for c in classes])
        centred = e - self.means[np.searchsorted(classes, y)]
        self.precision = LedoitWolf().fit(centred).precision_ if len(e) > 1 else np.eye(e.shape[1])
        self.centre, self.scale = e.mean(axis=0), e.std(axis=0) + 1e-9
        self.bank = (e - self.centre) / self.scale
        train = self.scores(logits, e, leave_out_self=True)
        self.thresholds = {name: float(np.quantile(s, self.quantile)) for name, s in train.items()}
        return self

    def scores(self, logits: np.ndarray, embeddings: np.ndarray, leave_out_self: bool = False) -> dict[str, np.ndarray]:
        logits = np.asarray(logits, dtype=np.float64)
        e = np.asarray(embeddings, dtype=np.float64)
        d = e[:, None, :] - self.means[None, :, :]
        maha = np.einsum("nkd,de,nke->nk", d, self.precision, d).min(axis=1)
        z = (e - self.centre) / self.scale
        dist = np.sqrt(np.maximum((z**2).sum(1)[:, None] + (self.bank**2).sum(1)[None, :] - 2 * z @ self.bank.T, 0))
        k = min(self.k, len(self.bank) - (1 if leave_out_self else 0))
        # on the training episodes themselves, each one's own point (distance 0) is not a neighbour
        knn = np.sort(dist, axis=1)[:, k - 1 + (1 if leave_out_self else 0)] if k >= 1 else np.zeros(len(e))
        return {"msp": 1 - softmax(logits).max(axis=1), "energy": -_logsumexp(logits), "mahalanobis": maha, "knn": knn}

    def decide(self, scores: dict[str, np.ndarray]) -> np.ndarray:
        """True where the chosen score is above its threshold: an unknown anomaly."""
        return np.asarray(scores[self.chosen]) > self.thresholds[self.chosen]

    # ---- saved beside the model (no pickles) ----
    def save(self, folder: Path) -> None:
        np.savez(
            folder / FILE,
            means=self.means,
            precision=self.precision,
            bank=self.bank,
            centre=self.centre,
            scale=self.scale,
        )
        (folder / "unknown.json").write_text(
            json.dumps(
                {"chosen": self.chosen, "quantile": self.quantile, "k": self.k, "thresholds": self.thresholds}, indent=1
            )
        )

    @staticmethod
    def load(folder: Path) -> "UnknownDetector | None":
        if not (folder / FILE).is_file():
            return None
        doc: dict[str, Any] = json.loads((folder / "unknown.json").read_text())
        out = UnknownDetector(doc["chosen"], doc["quantile"], doc["k"])
        with np.load(folder / FILE, allow_pickle=False) as arrays:
            out.means, out.precision, out.bank = arrays["means"], arrays["precision"], arrays["bank"]
            out.centre, out.scale = arrays["centre"], arrays["scale"]
        out.thresholds = {k: float(v) for k, v in doc["thresholds"].items()}
        return out


def unknown_from_probs(detector: UnknownDetector, probs: np.ndarray) -> dict[str, Any]:
    """fw monitor's verdict from one tick's class probabilities: the msp score (the one a tick's probabilities
    give; the others need the model's logits and features, which fw monitor's steppers do not keep) against its
    threshold from the training split."""
    value = float(1 - np.max(probs))
    threshold = detector.thresholds["msp"]
    return {"score": "msp", "value": value, "threshold": threshold, "unknown_anomaly": value > threshold}
