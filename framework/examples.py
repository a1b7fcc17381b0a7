"""Small synthetic episodes for the conformance suite (``testing.py``) and for plugin authors' own tests: the
classes ``safe`` and ``LOC``, every modality, episodes of different lengths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .datawriter import DatasetWriter
from .episodes import Episode, Stream

CLASSES = ["safe", "LOC"]
SAFE = "safe"


def example_episodes(n: int = 6, seed: int = 0) -> list[Episode]:
    """Small episodes of the classes ``safe`` and ``LOC`` (onset half-way) with every modality; each
    episode is a little longer than the one before, so batches hold padded steps."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        label = CLASSES[i % 2]
        duration = 1.2 + 0.3 * i
        shift = 1.0 if label == "LOC" else 0.0
        t_frames = np.arange(0, duration, 0.4)
        frames = [rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for _ in t_frames]
        audio = rng.normal(0, 0.05, int(16000 * duration)).astype(np.float32)
        audio[int(16000 * duration * 0.5) : int(16000 * duration * 0.6)] *= 8  # a loud event
        t_grip = np.arange(0, duration, 0.05)
        gripper = np.stack(
            [
                0.08 - 0.04 * (t_grip > duration / 2),
                10 + shift * 5 + rng.normal(0, 1, len(t_grip)),
                0.1 + rng.normal(0, 0.01, len(t_grip)),
            ],
            axis=1,
        )
        t_wrench = np.arange(0, duration, 0.1)
        wrench = rng.normal(shift, 1.0, (len(t_wrench), 6))
        t_sym = np.arange(0, duration, 0.25)
        symbols = [
            {
                "phase": "pick" if t < duration / 2 else "place",
                "skill": "pick-place",
                "objects": {
                    "cube": {
                        "role": "target",
                        "exists": "yes",
                        "moved": bool(shift and t > duration / 2),
                        "displacement": float(shift * t),
                        "tilt": 0.0,
                    },
                    "bowl": {"role": "container", "exists": "yes"},
                },
                "on": [["cube", "bowl", 0.01]] if t > duration / 2 else [],
            }
            for t in t_sym
        ]
        streams = {
            "frames": Stream("frames", t_frames, frames),
            "audio": Stream.audio(audio, 16000),
            "gripper": Stream("gripper", t_grip, gripper, columns=["opening", "force", "laser"]),
            "wrench": Stream("wrench", t_wrench, wrench, columns=["fx", "fy", "fz", "tx", "ty", "tz"]),
            "symbols": Stream("symbols", t_sym, symbols),
        }
        events = [
            {"start": 0.0, "end": duration * 0.4, "class": "ego-noise"},
            {"start": duration * 0.5, "end": duration * 0.6, "class": "drop"},
            {"start": duration * 0.7, "end": duration, "class": "no-sound"},
        ]
        out.append(
            Episode(
                f"ex{i:02d}",
                label,
                streams,
                onset=duration / 2 if label == "LOC" else None,
                group=f"g{i}",
                meta={"sound_events": events},
            )
        )
    return out


def write_example_dataset(folder: Path, n: int = 4) -> Path:
    """The example episodes as an on-disk data set (what a dataset's example parameters may point at)."""
    with DatasetWriter(folder, "example", CLASSES, SAFE) as writer:
        for ep in example_episodes(n):
            writer.add(ep)
    return folder
