"""What the stream detectors share: each feature centred and scaled on the rows they are fitted on."""

from __future__ import annotations

from typing import Any

import numpy as np


class Scaler:
    """Per feature: (x - mean) / max(std, floor), mean and std over the fit rows."""

    def __init__(self, floor: float):
        self.floor = floor
        self.mean: np.ndarray | None = None
        self.scale: np.ndarray | None = None

    def fit(self, rows: list[np.ndarray]) -> "Scaler":
        x = np.concatenate([np.asarray(r, dtype=np.float64) for r in rows])
        self.mean = x.mean(axis=0)
        self.scale = np.maximum(x.std(axis=0), self.floor)
        return self

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.mean is None or self.scale is None:
            raise RuntimeError("the detector is not fitted")
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.scale

    def state(self, prefix: str = "scaler") -> dict[str, Any]:
        return {f"{prefix}_mean": self.mean, f"{prefix}_scale": self.scale}

    def load_state(self, state: dict[str, Any], prefix: str = "scaler") -> None:
        self.mean = np.asarray(state[f"{prefix}_mean"], dtype=np.float64)
        self.scale = np.asarray(state[f"{prefix}_scale"], dtype=np.float64)


def safe_rows(X: list[np.ndarray], y: np.ndarray, onsets: list[int | None], safe: int | None) -> list[np.ndarray]:
    """The rows of normal execution: safe episodes whole, anomalous ones up to their onset (when it is known)."""
    out = []
    for rows, label, onset in zip(X, y, onsets):
        if safe is None or int(label) == safe:
            out.append(np.asarray(rows, dtype=np.float64))
        elif onset is not None and onset > 1:
            out.append(np.asarray(rows[:onset], dtype=np.float64))
    return [r for r in out if len(r)]
