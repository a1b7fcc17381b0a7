"""What flows between the components of a pipeline: :class:`Features`, a sequence (``values`` T x D on a clock,
``times`` T) or a vector (``values`` D), and the checks of what a component gives (:func:`features_problem` of its
features, :func:`probabilities_problem` of a head's class probabilities). Part of the plugin contract:
``fw.framework.contract`` imports them, and plugins import them from there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .episodes import Stream, storage_of

FeatureKind = Literal["sequence", "vector"]


@dataclass
class Features:
    values: np.ndarray
    times: np.ndarray | None = None
    kind: FeatureKind = "sequence"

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


def features_problem(out: Any, expected: str | None = None) -> str | None:
    """What keeps ``out`` from being the Features a component must give (``expected``: ``sequence`` or ``vector``,
    None for either), as the end of a sentence naming the component, or None. Costs one pass over the values."""
    if not isinstance(out, Features):
        return f"gave a {type(out).__name__}, not Features"
    if out.kind not in ("sequence", "vector"):
        return f"gave Features of kind {out.kind!r}; the kinds are sequence and vector"
    if expected is not None and out.kind != expected:
        return f"gave a {out.kind} where a {expected} is due (its tags say output: {expected})"
    values = out.values
    if not isinstance(values, np.ndarray):
        return f"gave values as a {type(values).__name__}; give a numpy array"
    if values.dtype.kind not in "biuf":
        return f"gave values of dtype {values.dtype}; give numbers"
    if out.kind == "sequence":
        if values.ndim != 2:
            return f"gave values of shape {values.shape} for a sequence, which is T x D (2-D)"
        times = out.times
        if times is None or np.ndim(times) != 1 or len(times) != len(values):
            n = "no" if times is None else f"{np.shape(times)} shaped" if np.ndim(times) != 1 else str(len(times))
            return f"gave {len(values)} rows and {n} times; a sequence has one time per row"
        if np.asarray(times).dtype.kind not in "iuf" or not np.isfinite(times).all():
            return "gave times that are not all finite numbers"
        back = np.flatnonzero(np.diff(np.asarray(times, dtype=np.float64)) < 0)
        if len(back):  # a stream's clock never goes back, and the fusions and per-step labels read it in order
            return (
                f"gave times that go back (row {int(back[0]) + 1} at {float(times[back[0] + 1]):g} s after "
                f"{float(times[back[0]]):g} s); a sequence's times only grow"
            )
    elif values.ndim != 1:
        return f"gave values of shape {values.shape} for a vector, which is D (1-D)"
    finite = np.isfinite(values) if values.dtype.kind == "f" else None
    if finite is not None and not finite.all():
        where = f" (first in row {int(np.argmin(finite.all(axis=1)))})" if out.kind == "sequence" else ""
        return f"gave {values.size - int(finite.sum())} NaN or infinite value(s){where}"
    return None


def probabilities_problem(probs: Any, n_classes: int, steps: bool, sums_to_one: bool = True) -> str | None:
    """What keeps one episode's class probabilities (C, or T x C with ``steps``) from being usable, or None.
    ``sums_to_one``: one class each (softmax, a fit head's predict_proba), not independent sigmoids."""
    try:
        probs = np.asarray(probs)
    except ValueError:  # ragged rows
        return "gave probabilities that are not one array"
    want = "T x C" if steps else "C"
    if probs.ndim != (2 if steps else 1) or probs.shape[-1] != n_classes:
        return f"gave probabilities of shape {probs.shape}; {want} with C = {n_classes} classes is due"
    if probs.dtype.kind not in "biuf" or not np.isfinite(probs).all():
        return "gave NaN or infinite probabilities"
    if probs.size and (probs.min() < -1e-6 or probs.max() > 1 + 1e-6):
        return f"gave probabilities outside [0, 1] (from {probs.min():.4g} to {probs.max():.4g})"
    if sums_to_one and probs.size and np.abs(probs.sum(axis=-1) - 1).max() > 1e-3:
        sums = probs.sum(axis=-1).reshape(-1)
        worst = sums[np.argmax(np.abs(sums - 1))]
        return f"gave probabilities that sum to {worst:.4g}, not 1, over the classes"
    return None
