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

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.episodes import closest
from fw.framework.errors import CompositionError


class EarlyWindowConfig(Config):
    ws: float = Field(2.0, ge=0, description="window size (s): an event reaches observations within +-ws")
    base: str | None = Field(None, description="stream whose observations are the steps (default: the first)")
    events: list[str] | None = Field(
        None, description="streams of class events spread by priority (default: streams named audio or sound)"
    )


def spread_events(
    base_times: np.ndarray, event_times: np.ndarray, event_classes: np.ndarray, n_classes: int, ws: float
) -> np.ndarray:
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


class EarlyWindow:
    """Early fusion (Algorithm 2): each visual observation + the sound class within +-ws by priority + the closest
    gripper reading."""

    def __init__(self, config: EarlyWindowConfig):
        self.config = config

    def _roles(self, names: list[str]) -> tuple[str, list[str]]:
        base = self.config.base or names[0]
        if base not in names:
            raise CompositionError(
                f"early-window: base stream '{base}' is not a stream of the study ({', '.join(names)})"
            )
        events = self.config.events
        if events is None:
            events = [n for n in names if n != base and n in ("audio", "sound", "sounds")]
        bad = [e for e in events if e not in names or e == base]
        if bad:
            raise CompositionError(
                f"early-window: event stream '{bad[0]}' is not another stream of the study "
                f"({', '.join(n for n in names if n != base)}); fix fusion.early-window.events"
            )
        return base, events

    def check_streams(self, names: list[str]) -> None:
        self._roles(names)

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

    def online(self) -> OnlineEarlyWindow:
        """Online with the lag of its window: see :class:`OnlineEarlyWindow`."""
        return OnlineEarlyWindow(self)


class OnlineEarlyWindow:
    """Algorithm 2 online: a base observation at time t is fused once every event stream has an event after
    t + ws (no later event can reach it) and every other stream a reading at or after t (its closest
    reading is known). The lag is ws plus one reading period of the slowest stream; at the end of the
    stream everything left is fused as offline."""

    def __init__(self, fusion: EarlyWindow):
        self.fusion = fusion
        self.prefix: dict[str, Features] = {}
        self.emitted = 0  # base observations fused so far
        self.names: list[str] | None = None
        self.lag_s = fusion.config.ws

    def _add(self, name: str, f: Features | None) -> None:
        if f is None or len(f.values) == 0:
            return
        old = self.prefix.get(name)
        if old is not None and len(old.values) == 0 and old.times is not None:
            old = None
        if old is None or len(old.values) == 0:
            self.prefix[name] = f
        else:
            self.prefix[name] = Features(
                np.concatenate([old.values, f.values]), np.concatenate([old.times, f.times]), "sequence"
            )

    def _fuse(self, final: bool) -> Features | None:
        names = self.names or []
        base, events = self.fusion._roles(names)
        b = self.prefix.get(base)
        if b is None or len(b.values) <= self.emitted:
            return None
        times = b.times[self.emitted :]
        ws = self.fusion.config.ws
        ready = len(times)
        if not final:
            for n in names:
                f = self.prefix.get(n)
                if n == base:
                    continue
                if f is None or len(f.values) == 0:
                    return None
                latest = float(f.times[-1])
                # an event after t + ws settles t; a reading at or after t settles its closest reading
                count = (
                    np.searchsorted(times, latest - ws, side="left")
                    if n in events
                    else np.searchsorted(times, latest, side="right")
                )
                ready = min(ready, int(count))
        if ready <= 0:
            return None
        part = {n: self.prefix[n] for n in names if n != base}
        part = {base: Features(b.values[self.emitted : self.emitted + ready], times[:ready], "sequence"), **part}
        out = self.fusion.combine({n: part[n] for n in names})
        self.emitted += ready
        self._trim(base, events)
        return out

    def _trim(self, base: str, events: list[str]) -> None:
        """Drop what no later base observation can use, so a tick costs the same late in an episode."""
        b = self.prefix[base]
        # the next base observation comes at or after this one
        nxt = float(b.times[self.emitted]) if self.emitted < len(b.values) else float(b.times[-1])
        b = Features(b.values[self.emitted :], b.times[self.emitted :], "sequence")
        self.prefix[base], self.emitted = b, 0
        for n, f in self.prefix.items():
            if n == base or f is None or len(f.values) == 0:
                continue
            if n in events:
                keep = f.times >= nxt - self.fusion.config.ws - 1e-9
            else:
                first = max(0, int(np.searchsorted(f.times, nxt, side="left")) - 1)
                keep = np.arange(len(f.times)) >= first
            self.prefix[n] = Features(f.values[keep], f.times[keep], "sequence")

    def push(self, new: dict[str, Features | None]) -> Features | None:
        if self.names is None:
            self.names = list(new)
        for name, f in new.items():
            self._add(name, f)
        return self._fuse(final=False)

    def finish(self) -> Features | None:
        return self._fuse(final=True)


@hookimpl
def fw_register(registry):
    registry.add(
        "fusion",
        "early-window",
        EarlyWindow,
        config=EarlyWindowConfig,
        tags={"input": "sequence", "output": "sequence", "trainer": "fit"},
    )
