"""The convolution-kernel classifiers of aeon on multivariate series, the peers a time-series practitioner picks, one
label per episode: random kernels turn each series into a fixed vector, and a ridge classifier (with its own
cross-validated penalty) labels it, as aeon's classifiers do.

- ``minirocket``: MiniRocket (84 fixed kernels over many dilations, biases from the training series; the share of
  positive values per kernel).
- ``multirocket``: MultiRocket (MiniRocket's kernels on the series and on its first difference, four pooling
  operators each: the share of positive values, their mean, the mean index of positives, the longest run).
- ``hydra``: HYDRA (groups of random kernels that compete: per time step the kernel of a group that matches best
  is counted), with aeon's sparse scaling (square root, features that are zero stay zero).

Sequences of unequal length are resampled to the median length (at least 9 steps, the kernels' length). The kernels
draw from the split's seed unless the config names one. Each saves plain arrays (npz) and JSON: the fitted kernels'
parameters, the scaler and the linear weights; nothing is pickled.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.errors import FwError
from fw.plugins.classifiers.classical import LinearHead

KERNEL_LENGTH = 9


def _resample(values: np.ndarray, length: int) -> np.ndarray:
    """T x D -> length x D by linear interpolation over the step index."""
    if len(values) == length:
        return values
    src = np.linspace(0, 1, len(values))
    dst = np.linspace(0, 1, length)
    return np.stack([np.interp(dst, src, values[:, d]) for d in range(values.shape[1])], axis=1)


def _aeon(what: str) -> Any:
    """A class of aeon's convolution-based transforms, or a one-line error when aeon is missing."""
    try:
        from aeon.transformations.collection import convolution_based

        if what == "hydra":
            from aeon.transformations.collection.convolution_based._hydra import _HydraInternal

            return _HydraInternal
        return getattr(convolution_based, what)
    except ImportError:
        raise FwError("the rocket heads need aeon: pip install 'fw[aeon]' (or pip install aeon)") from None


class _Rocket(LinearHead, ABC):
    """Resampled panel -> random-kernel features -> standardised -> ridge (RidgeClassifierCV), from stored arrays."""

    name = ""

    def __init__(self, config: Any):
        self.config = config
        self.length = 0
        self.split_seed = 0

    def use_seed(self, seed: int) -> None:
        self.split_seed = seed

    def _seed(self) -> int:
        return self.config.seed if self.config.seed is not None else self.split_seed

    def _panel(self, X: list[Features]) -> np.ndarray:
        if any(f.kind != "sequence" for f in X):
            raise FwError(f"{self.name} takes the sequences themselves: give the stream no pooling encoder")
        return np.stack([_resample(np.asarray(f.values, np.float64), self.length).T for f in X]).astype(np.float32)

    # what each kernel family adds: fit its kernels on a panel, transform a panel, its arrays and back
    @abstractmethod
    def _fit_kernels(self, panel: np.ndarray) -> None:
        raise NotImplementedError

    @abstractmethod
    def _features(self, panel: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @abstractmethod
    def _kernel_arrays(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    @abstractmethod
    def _load_kernels(self, arrays: dict[str, np.ndarray]) -> None:
        raise NotImplementedError

    def _scale_fit(self, F: np.ndarray) -> np.ndarray:
        self.mean, self.std = F.mean(0), F.std(0) + 1e-9
        return (F - self.mean) / self.std

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        from sklearn.linear_model import RidgeClassifierCV

        self.length = max(KERNEL_LENGTH, int(np.median([len(f.values) for f in X])))
        panel = self._panel(X)
        state = np.random.get_state()  # aeon seeds NumPy's global generator: leave it as it was
        try:
            self._fit_kernels(panel)
        finally:
            np.random.set_state(state)
        F = self._features(panel)
        ridge = RidgeClassifierCV(alphas=np.logspace(-3, 3, 10))
        ridge.fit(self._scale_fit(F), y)
        self._store(ridge, F.shape[1])

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        return self._proba(self._features(self._panel(X)))

    def logits(self, X: list[Features]) -> np.ndarray:
        """The ridge scores before the softmax (for the energy unknown-anomaly score)."""
        return self._logits(self._features(self._panel(X)))

    def save(self, folder: Path) -> None:
        self._save_arrays(folder, self.name, length=np.array(self.length), **self._kernel_arrays())

    def load(self, folder: Path) -> None:
        arrays = self._load_arrays(folder, self.name)
        self.length = int(arrays.pop("length"))
        self._load_kernels(arrays)


def _tuple_arrays(prefix: str, values: tuple) -> dict[str, np.ndarray]:
    return {f"{prefix}{i}": np.asarray(v) for i, v in enumerate(values)} | {f"{prefix}n": np.array(len(values))}


def _arrays_tuple(prefix: str, arrays: dict[str, np.ndarray]) -> tuple:
    return tuple(arrays[f"{prefix}{i}"] for i in range(int(arrays[f"{prefix}n"])))


class MiniRocketConfig(Config):
    kernels: int = Field(10000, ge=84, description="number of features (MiniRocket's n_kernels)")
    max_dilations: int = Field(32, ge=1, description="max dilations per kernel")
    seed: int | None = Field(None, description="none: the split's seed")


class MiniRocket(_Rocket):
    """MiniRocket (aeon) features + ridge classifier: the well-known time-series peer baseline."""

    name = "minirocket"

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"kernels": 84, "max_dilations": 4}

    def _new(self) -> Any:
        return _aeon("MiniRocket")(
            n_kernels=self.config.kernels,
            max_dilations_per_kernel=self.config.max_dilations,
            random_state=self._seed(),
            n_jobs=1,
        )

    def _fit_kernels(self, panel: np.ndarray) -> None:
        self.transform = self._new()
        self.transform.fit(panel)

    def _features(self, panel: np.ndarray) -> np.ndarray:
        # aeon's own transform step, on the stored fitted parameters (dilations, features per dilation, biases)
        self.transform._n_jobs = 1
        return np.asarray(self.transform._transform(panel), dtype=np.float64)

    def _kernel_arrays(self) -> dict[str, np.ndarray]:
        return _tuple_arrays("param", self.transform.parameters)

    def _load_kernels(self, arrays: dict[str, np.ndarray]) -> None:
        self.transform = self._new()
        self.transform.parameters = _arrays_tuple("param", arrays)


class MultiRocketConfig(Config):
    kernels: int = Field(
        1000, ge=84, description="MultiRocket's n_kernels (aeon's default 6250; features are about 8 times as many)"
    )
    max_dilations: int = Field(32, ge=1, description="max dilations per kernel")
    features_per_kernel: int = Field(4, ge=1, le=4, description="pooling operators per kernel (PPV, MPV, MIPV, LSPV)")
    seed: int | None = Field(None, description="none: the split's seed")


class MultiRocket(_Rocket):
    """MultiRocket (aeon) features on the series and its first difference + ridge classifier."""

    name = "multirocket"

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"kernels": 84, "max_dilations": 4}

    def _new(self, seed: int | None) -> Any:
        c = self.config
        return _aeon("MultiRocket")(
            n_kernels=c.kernels,
            max_dilations_per_kernel=c.max_dilations,
            n_features_per_kernel=c.features_per_kernel,
            random_state=seed,
            n_jobs=1,
        )

    def _fit_kernels(self, panel: np.ndarray) -> None:
        self.transform = self._new(self._seed())
        self.transform.fit(panel)

    def _features(self, panel: np.ndarray) -> np.ndarray:
        return np.asarray(self.transform._transform(panel), dtype=np.float64)

    def _kernel_arrays(self) -> dict[str, np.ndarray]:
        t = self.transform
        return (
            _tuple_arrays("param", t.parameter)
            | _tuple_arrays("diff", t.parameter1)
            | {"seed": np.array(-1 if t.random_state_ is None else t.random_state_)}
        )

    def _load_kernels(self, arrays: dict[str, np.ndarray]) -> None:
        seed = int(arrays["seed"])
        self.transform = self._new(None if seed < 0 else seed)
        self.transform.parameter = _arrays_tuple("param", arrays)
        self.transform.parameter1 = _arrays_tuple("diff", arrays)
        self.transform.random_state_ = None if seed < 0 else seed
        self.transform._n_jobs = 1


class HydraConfig(Config):
    kernels: int = Field(8, ge=1, description="kernels per group (aeon's n_kernels)")
    groups: int = Field(
        64, ge=2, description="competing groups (aeon's n_groups); features are 4 x kernels x groups per dilation"
    )
    max_channels: int = Field(8, ge=1, description="most channels summed into one kernel's input")
    seed: int | None = Field(None, description="none: the split's seed")


class Hydra(_Rocket):
    """HYDRA (aeon): competing random convolution kernels, counted per group, sparse-scaled + ridge classifier."""

    name = "hydra"

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"kernels": 4, "groups": 8}

    def _new(self, n_timepoints: int, n_channels: int) -> Any:
        import torch

        c = self.config
        with torch.random.fork_rng():  # the kernels draw from the seed, not from (nor into) torch's global generator
            torch.manual_seed(self._seed())
            return _aeon("hydra")(n_timepoints, n_channels, k=c.kernels, g=c.groups, max_num_channels=c.max_channels)

    def _fit_kernels(self, panel: np.ndarray) -> None:
        self.shape = panel.shape[1:]
        self.hydra = self._new(panel.shape[2], panel.shape[1])

    def _features(self, panel: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            F = self.hydra(torch.from_numpy(np.ascontiguousarray(panel, np.float32))).numpy()
        return np.sqrt(np.clip(F.astype(np.float64), 0, None))

    def _scale_fit(self, F: np.ndarray) -> np.ndarray:
        # aeon's sparse scaler: features never positive keep a tiny spread, zeros stay zero
        epsilon = (F == 0).mean(0) ** 4 + 1e-8
        self.mean, self.std = F.mean(0), F.std(0, ddof=1) + epsilon
        return self._scaled(F)

    def _scaled(self, F: np.ndarray) -> np.ndarray:
        return np.where(F != 0, (F - self.mean) / self.std, 0.0)

    def _logits(self, F: np.ndarray) -> np.ndarray:
        return self._scaled(F) @ self.coef.T + self.intercept

    def _kernel_arrays(self) -> dict[str, np.ndarray]:
        return {
            "W": self.hydra.W.numpy(),
            "channels": np.stack([i.numpy() for i in self.hydra.idx]),
            "shape": np.array(self.shape),
        }

    def _load_kernels(self, arrays: dict[str, np.ndarray]) -> None:
        import torch

        self.shape = tuple(int(v) for v in arrays["shape"])
        self.hydra = self._new(self.shape[1], self.shape[0])
        if tuple(self.hydra.W.shape) != arrays["W"].shape:
            raise FwError(
                f"hydra: the saved kernels {arrays['W'].shape} do not fit this config's "
                f"{tuple(self.hydra.W.shape)} (kernels, groups): load with the study the model was saved with"
            )
        self.hydra.W = torch.from_numpy(arrays["W"])
        self.hydra.idx = [torch.from_numpy(a) for a in arrays["channels"]]


@hookimpl
def fw_register(registry):
    tags = {"input": "sequence", "steps": False, "trainer": "fit"}
    registry.add("head", "minirocket", MiniRocket, config=MiniRocketConfig, tags=tags)
    registry.add("head", "multirocket", MultiRocket, config=MultiRocketConfig, tags=tags)
    registry.add("head", "hydra", Hydra, config=HydraConfig, tags=tags)
