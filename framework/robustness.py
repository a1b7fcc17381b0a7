"""Test-time corruption of episodes, for robustness curves (thesis Fig. 6.17).

A corrupted episode gets its own id (``<id>~pixel-dropout-<p>-<seed>``), so its frozen features
are cached apart from the clean ones and reused by every later run with the same noise.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .episodes import Episode, Stream


class _DroppedFrames:
    """The frames of a stream with each pixel zeroed with probability p (computed when read)."""

    def __init__(self, frames, p: float, seed: int):
        self.frames, self.p, self.seed = frames, p, seed

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> np.ndarray:
        frame = np.asarray(self.frames[i])
        rng = np.random.default_rng([self.seed, i])
        keep = rng.random(frame.shape[:2]) >= self.p  # a pixel is zeroed in all its channels
        return frame * (keep[..., None] if frame.ndim == 3 else keep).astype(frame.dtype)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def pixel_dropout(episode: Episode, p: float, seed: int, modality: str = "frames") -> Episode:
    """A copy of ``episode`` whose ``modality`` frames have each pixel zeroed with probability ``p``."""
    if p <= 0 or modality not in episode.streams:
        return episode
    stream = episode.streams[modality]
    dropped = Stream(stream.modality, stream.times, _DroppedFrames(stream.data, p, seed), stream.rate, stream.columns)
    streams = {**episode.streams, modality: dropped}
    return dataclasses.replace(episode, id=f"{episode.id}~pixel-dropout-{p:g}-{seed}", streams=streams)
