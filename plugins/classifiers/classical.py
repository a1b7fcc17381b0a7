"""Classical baselines, fitted without gradients (scikit-learn), one label per episode.

- ``logreg``: multinomial logistic regression on one vector per episode (e.g. the ``pool``
  statistics of a force/torque sequence) — the classical baseline of the UCI studies.

``LinearHead`` is what every head whose scores are a linear map of standardised features shares (logreg here, the
ridge classifiers of the rocket heads): it saves plain arrays (npz) and JSON, the scaler and the linear weights;
nothing is pickled. The tree ensembles are ``trees.py``, aeon's kernel classifiers ``rocket.py``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.errors import FwError
from fw.framework.openset import softmax


UNSEEN = -1e9  # the intercept of a class a linear fit never saw: never predicted


def linear_arrays(model: Any, n_classes: int, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """A fitted scikit-learn linear classifier's weights as C x D and C arrays over every class index: a class the fit
    never saw gets the intercept ``UNSEEN`` (never predicted); a binary fit's one row is the second class's score."""
    n = n_classes or int(max(model.classes_)) + 1
    coef = np.zeros((n, n_features))
    intercept = np.full(n, UNSEEN)
    if coef.shape[0] and model.coef_.shape[0] == 1 and len(model.classes_) == 2:
        a, b = model.classes_
        coef[b], intercept[b] = model.coef_[0], model.intercept_[0]
        coef[a], intercept[a] = 0.0, 0.0
    else:
        coef[model.classes_], intercept[model.classes_] = model.coef_, model.intercept_
    return coef, intercept


def linear_count(coef: np.ndarray | None, intercept: np.ndarray | None) -> int:
    """The numbers a linear fit learnt, from ``linear_arrays``' padded arrays: D weights and an intercept for each
    class row the fit gave (not the rows of classes it never saw, nor a binary fit's zero row)."""
    if coef is None or intercept is None:
        return 0
    learnt = (intercept != UNSEEN) & (np.any(coef != 0, axis=1) | (intercept != 0))
    return int(learnt.sum() * (coef.shape[1] + 1))


class LogregConfig(Config):
    C: float = Field(1.0, gt=0, description="inverse regularisation strength")
    class_weight: bool = Field(True, description="balanced class weights")
    max_iter: int = Field(2000, ge=10, description="iterations of the solver")


class LinearHead:
    """Standardised features -> softmax of a linear map, from stored arrays."""

    mean: np.ndarray | None = None
    std: np.ndarray | None = None
    coef: np.ndarray | None = None
    intercept: np.ndarray | None = None
    n_classes = 0

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.n_classes = len(classes)

    def _store(self, model: Any, n_features: int) -> None:
        self.coef, self.intercept = linear_arrays(model, self.n_classes, n_features)

    def _logits(self, Z: np.ndarray) -> np.ndarray:
        return ((Z - self.mean) / self.std) @ self.coef.T + self.intercept

    def _proba(self, Z: np.ndarray) -> np.ndarray:
        return softmax(self._logits(Z))

    def _save_arrays(self, folder: Path, name: str, **extra: np.ndarray) -> None:
        np.savez(
            folder / f"{name}.npz", mean=self.mean, std=self.std, coef=self.coef, intercept=self.intercept, **extra
        )
        (folder / f"{name}.json").write_text(json.dumps({"n_classes": self.n_classes}))

    def _load_arrays(self, folder: Path, name: str) -> dict[str, np.ndarray]:
        self.n_classes = json.loads((folder / f"{name}.json").read_text())["n_classes"]
        with np.load(folder / f"{name}.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        self.mean, self.std, self.coef, self.intercept = (arrays.pop(k) for k in ("mean", "std", "coef", "intercept"))
        return arrays

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        raise FwError(f"{type(self).__name__.lower()} gives one label per episode: use decision: episode")

    def parameter_count(self) -> int:
        """The linear map's weights and intercepts (the standardisation's means and scales apart)."""
        return linear_count(self.coef, self.intercept)


class Logreg(LinearHead):
    """Multinomial logistic regression on one vector per episode (a classical baseline)."""

    def __init__(self, config: LogregConfig):
        self.config = config

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        from sklearn.linear_model import LogisticRegression

        V = np.stack([f.values for f in X]).astype(np.float64)
        self.mean, self.std = V.mean(0), V.std(0) + 1e-9
        model = LogisticRegression(
            C=self.config.C,
            max_iter=self.config.max_iter,
            class_weight="balanced" if self.config.class_weight else None,
        )
        model.fit((V - self.mean) / self.std, y)
        self._store(model, V.shape[1])

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        return self._proba(np.stack([f.values for f in X]).astype(np.float64))

    def logits(self, X: list[Features]) -> np.ndarray:
        """The linear scores before the softmax (for the energy unknown-anomaly score)."""
        return self._logits(np.stack([f.values for f in X]).astype(np.float64))

    def save(self, folder: Path) -> None:
        self._save_arrays(folder, "logreg")

    def load(self, folder: Path) -> None:
        self._load_arrays(folder, "logreg")


@hookimpl
def fw_register(registry):
    registry.add(
        "head", "logreg", Logreg, config=LogregConfig, tags={"input": "vector", "steps": False, "trainer": "fit"}
    )
