"""The interfaces components implement, by kind and trainer tag.

Encoders, fusions and heads come in two trainer flavours:

- ``trainer: fit`` — a scikit-learn style object: ``fit`` on the train split, then a pure
  ``transform``/``predict``. Runs before (encoders) or instead of (heads) neural training.
- ``trainer: lightning`` — an object whose ``build(...)`` returns a ``torch.nn.Module``;
  every such module of a study is trained end to end in one ``LightningModule``.

Between components flow :class:`Features`: a sequence (``values`` T x D with ``times``) or
a vector (``values`` D). Neural modules receive padded batches: ``x`` B x T x D with a
boolean ``mask`` B x T for sequences, ``x`` B x D for vectors.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from .episodes import Episode, Stream, storage_of

Kind = Literal["sequence", "vector"]


@dataclass
class Features:
    values: np.ndarray
    times: np.ndarray | None = None
    kind: Kind = "sequence"

    @property
    def dim(self) -> int:
        return int(self.values.shape[-1])

    @staticmethod
    def vector(values: np.ndarray) -> "Features":
        return Features(np.asarray(values, dtype=np.float32).reshape(-1), None, "vector")

    @staticmethod
    def from_stream(stream: Stream) -> "Features":
        """A numeric (table) stream taken as it is: its channels on its own clock."""
        if storage_of(stream.modality) != "table":
            raise TypeError(f"a raw '{stream.modality}' stream is not numeric; give its stream an encoder")
        values = np.asarray(stream.data, dtype=np.float32).reshape(len(stream.times), -1)
        return Features(values, np.asarray(stream.times, dtype=np.float64), "sequence")


@runtime_checkable
class FitEncoder(Protocol):
    def fit(self, inputs: list[Any], episodes: list[Episode]) -> None:
        """Learn from the train split (``inputs`` are streams or the previous encoder's features)."""

    def transform(self, item: Any) -> Features: ...

    def state(self) -> dict[str, Any]:
        """What ``fit`` learnt, as numpy arrays and JSON values (saved without pickles)."""

    def load_state(self, state: dict[str, Any]) -> None: ...


@runtime_checkable
class NeuralEncoder(Protocol):
    def build(self, in_dim: int) -> Any:
        """A torch module with attribute ``out_dim``: (x, mask) -> sequence B x T x out_dim or vector B x out_dim."""


@runtime_checkable
class Fusion(Protocol):
    def combine(self, features: dict[str, Features]) -> Features:
        """Fuse the streams of one episode (numpy, before any neural training)."""


@runtime_checkable
class NeuralFusion(Protocol):
    def build(self, in_dims: dict[str, int]) -> Any:
        """A torch module with ``out_dim``: dict of stream vectors B x D -> B x out_dim."""


@runtime_checkable
class NeuralHead(Protocol):
    def build(self, in_dim: int, n_classes: int, steps: bool) -> Any:
        """A torch module: (x, mask) -> logits B x T x C when ``steps`` else B x C."""


@runtime_checkable
class FitHead(Protocol):
    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None: ...

    def predict_proba(self, X: list[Features]) -> np.ndarray: ...

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        """Per-step class indices (heads tagged ``steps: True``)."""

    def save(self, folder: Path) -> None:
        """Write the fitted model in a safe format (no pickles)."""

    def load(self, folder: Path) -> None: ...

    # optional: ``bind(classes, safe_class)`` is called with the data set's classes before ``fit``
