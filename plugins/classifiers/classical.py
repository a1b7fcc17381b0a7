"""Classical baselines, fitted without gradients (scikit-learn, aeon), one label per episode.

- ``logreg``: multinomial logistic regression on one vector per episode (e.g. the ``pool``
  statistics of a force/torque sequence) — the classical baseline of the UCI studies.
- ``minirocket``: the peer a time-series practitioner would pick: MiniRocket features (aeon's
  transform: random dilated convolution kernels, proportion of positive values) and a ridge
  classifier with built-in cross-validation, on the raw sequences. Sequences of unequal length
  are resampled to the median length (at least 9 steps, MiniRocket's minimum).

Both save plain arrays (npz) and JSON: the fitted kernels' dilations and biases, the scaler and
the linear weights; nothing is pickled.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fw.framework.contract import Features, hookimpl
from fw.framework.errors import FwError
from fw.framework.openset import softmax


def linear_arrays(model: Any, n_classes: int, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """A fitted scikit-learn linear classifier's weights as C x D and C arrays over every class index: a class the fit
    never saw gets an intercept of -1e9 (never predicted); a binary fit's one row is the second class's score."""
    n = n_classes or int(max(model.classes_)) + 1
    coef = np.zeros((n, n_features))
    intercept = np.full(n, -1e9)
    if coef.shape[0] and model.coef_.shape[0] == 1 and len(model.classes_) == 2:
        a, b = model.classes_
        coef[b], intercept[b] = model.coef_[0], model.intercept_[0]
        coef[a], intercept[a] = 0.0, 0.0
    else:
        coef[model.classes_], intercept[model.classes_] = model.coef_, model.intercept_
    return coef, intercept


class LogregConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    C: float = Field(1.0, gt=0, description="inverse regularisation strength")
    class_weight: bool = Field(True, description="balanced class weights")
    max_iter: int = Field(2000, ge=10)


class _Linear:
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
        np.savez(folder / f"{name}.npz", mean=self.mean, std=self.std, coef=self.coef, intercept=self.intercept,
                 **extra)
        (folder / f"{name}.json").write_text(json.dumps({"n_classes": self.n_classes}))

    def _load_arrays(self, folder: Path, name: str) -> dict[str, np.ndarray]:
        self.n_classes = json.loads((folder / f"{name}.json").read_text())["n_classes"]
        with np.load(folder / f"{name}.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        self.mean, self.std, self.coef, self.intercept = (arrays.pop(k) for k in ("mean", "std", "coef", "intercept"))
        return arrays

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        raise FwError(f"{type(self).__name__.lower()} gives one label per episode: use decision: episode")


class Logreg(_Linear):
    """Multinomial logistic regression on one vector per episode (a classical baseline)."""

    def __init__(self, config: LogregConfig):
        self.config = config

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        from sklearn.linear_model import LogisticRegression
        V = np.stack([f.values for f in X]).astype(np.float64)
        self.mean, self.std = V.mean(0), V.std(0) + 1e-9
        model = LogisticRegression(C=self.config.C, max_iter=self.config.max_iter,
                                   class_weight="balanced" if self.config.class_weight else None)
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


class MiniRocketConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kernels: int = Field(10000, ge=84, description="number of features (MiniRocket's n_kernels)")
    max_dilations: int = Field(32, ge=1, description="max dilations per kernel")
    seed: int = 0


def _resample(values: np.ndarray, length: int) -> np.ndarray:
    """T x D -> length x D by linear interpolation over the step index."""
    if len(values) == length:
        return values
    src = np.linspace(0, 1, len(values))
    dst = np.linspace(0, 1, length)
    return np.stack([np.interp(dst, src, values[:, d]) for d in range(values.shape[1])], axis=1)


class MiniRocket(_Linear):
    """MiniRocket (aeon) features + ridge classifier: the well-known time-series peer baseline."""

    def __init__(self, config: MiniRocketConfig):
        self.config = config
        self.length = 0
        self.transform: Any = None

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"kernels": 84, "max_dilations": 4}

    def _panel(self, X: list[Features]) -> np.ndarray:
        return np.stack([_resample(np.asarray(f.values, np.float64), self.length).T for f in X]).astype(np.float32)

    def _transformer(self) -> Any:
        try:
            from aeon.transformations.collection.convolution_based import MiniRocket as AeonMiniRocket
        except ImportError:
            raise FwError("minirocket needs aeon: pip install aeon") from None
        return AeonMiniRocket(n_kernels=self.config.kernels, max_dilations_per_kernel=self.config.max_dilations,
                              random_state=self.config.seed, n_jobs=1)

    def _features(self, panel: np.ndarray) -> np.ndarray:
        # aeon's own transform step, on the stored fitted parameters (dilations, features per dilation, biases)
        self.transform._n_jobs = 1
        return np.asarray(self.transform._transform(panel), dtype=np.float64)

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        from sklearn.linear_model import RidgeClassifierCV
        self.length = max(9, int(np.median([len(f.values) for f in X])))
        panel = self._panel(X)
        self.transform = self._transformer()
        self.transform.fit(panel)
        F = self._features(panel)
        self.mean, self.std = F.mean(0), F.std(0) + 1e-9
        ridge = RidgeClassifierCV(alphas=np.logspace(-3, 3, 10))
        ridge.fit((F - self.mean) / self.std, y)
        self._store(ridge, F.shape[1])

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        return self._proba(self._features(self._panel(X)))

    def save(self, folder: Path) -> None:
        params = self.transform.parameters
        extra = {f"param{i}": np.asarray(p) for i, p in enumerate(params)}
        self._save_arrays(folder, "minirocket", length=np.array(self.length), n_params=np.array(len(params)), **extra)

    def load(self, folder: Path) -> None:
        arrays = self._load_arrays(folder, "minirocket")
        self.length = int(arrays["length"])
        self.transform = self._transformer()
        self.transform.parameters = tuple(arrays[f"param{i}"] for i in range(int(arrays["n_params"])))


@hookimpl
def fw_register(registry):
    registry.add("head", "logreg", Logreg, config=LogregConfig,
                 tags={"input": "vector", "steps": False, "trainer": "fit"})
    registry.add("head", "minirocket", MiniRocket, config=MiniRocketConfig,
                 tags={"input": "sequence", "steps": False, "trainer": "fit"})
