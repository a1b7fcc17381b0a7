"""Early fusion of asynchronous streams, exactly as the thesis' Algorithm 2 (§5.3.1.1).

Every observation of the ``base`` stream (the visual one) becomes one fused step:

- each **event** stream (the sound classes: one-hot rows, columns in priority order, the last one
  the "nothing heard" class) is spread to every base observation within ``ws`` seconds of the
  event; where two events reach one observation, the higher priority wins (drop > ego-noise >
  no-sound); base observations that no event reaches get the last class (no-sound);
- every other stream contributes its reading closest in time (the proprioceptive readings).

The fused step is [base features, event one-hots, closest readings] in the order of the streams.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fw.framework.components import Features
from fw.framework.errors import CompositionError
from fw.framework.hookspecs import hookimpl


class EarlyWindowConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    ws: float = Field(2.0, ge=0, description="window size (s): an event reaches observations within +-ws")
    base: str | None = Field(None, description="stream whose observations are the steps (default: the first)")
    events: list[str] | None = Field(None, description="streams of class events spread by priority "
                                                       "(default: streams named audio or sound)")


def spread_events(base_times: np.ndarray, event_times: np.ndarray, event_classes: np.ndarray, n_classes: int,
                  ws: float) -> np.ndarray:
    """Algorithm 2, lines 1-9, for one event stream: the class index of every base observation.

    ``event_classes`` are indices with 0 the highest priority; ``n_classes - 1`` (the lowest) fills
    the observations no event reaches."""
    matched = np.full(len(base_times), -1)
    for t, c in zip(event_times, event_classes):
        near = np.abs(base_times - t) <= ws + 1e-9
        better = near & ((matched < 0) | (c < matched))
        matched[better] = c
    matched[matched < 0] = n_classes - 1
    return matched


def closest(base_times: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the reading closest in time to every base observation."""
    if len(times) == 0:
        raise ValueError("a stream without readings cannot complement the base stream")
    right = np.clip(np.searchsorted(times, base_times), 0, len(times) - 1)
    left = np.clip(right - 1, 0, len(times) - 1)
    return np.where(np.abs(times[left] - base_times) <= np.abs(times[right] - base_times), left, right)


class EarlyWindow:
    """Early fusion (Algorithm 2): each visual observation + the sound class within +-ws by priority + the closest
    gripper reading."""

    def __init__(self, config: EarlyWindowConfig):
        self.config = config

    def _roles(self, names: list[str]) -> tuple[str, list[str]]:
        base = self.config.base or names[0]
        if base not in names:
            raise CompositionError(f"early-window: base stream '{base}' is not a stream of the study ({', '.join(names)})")
        events = self.config.events
        if events is None:
            events = [n for n in names if n != base and n in ("audio", "sound", "sounds")]
        bad = [e for e in events if e not in names or e == base]
        if bad:
            raise CompositionError(f"early-window: event stream '{bad[0]}' is not another stream of the study")
        return base, events

    def combine(self, features: dict[str, Features]) -> Features:
        names = list(features)
        base, events = self._roles(names)
        b = features[base]
        if b.times is None:
            raise CompositionError(f"early-window: stream '{base}' has no times")
        parts = [b.values]
        for name in names:
            if name == base:
                continue
            f = features[name]
            if f.kind != "sequence" or f.times is None:
                raise CompositionError(f"early-window fuses timed sequences; stream '{name}' gives a {f.kind}")
            if name in events:
                n = f.dim
                classes = f.values.argmax(axis=1) if len(f.values) else np.zeros(0, int)
                parts.append(np.eye(n, dtype=np.float32)[spread_events(b.times, f.times, classes, n, self.config.ws)])
            else:
                parts.append(f.values[closest(b.times, f.times)])
        return Features(np.concatenate(parts, axis=1).astype(np.float32), b.times, "sequence")


@hookimpl
def fw_register(registry):
    registry.add("fusion", "early-window", EarlyWindow, config=EarlyWindowConfig,
                 tags={"input": "sequence", "output": "sequence", "trainer": "fit"})
