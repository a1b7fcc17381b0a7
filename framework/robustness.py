"""Test-time corruption of episodes, for robustness curves (thesis Fig. 6.17).

A corrupted episode gets its own id (``<id>~pixel-dropout-<p>-<seed>``), so its frozen features
are cached apart from the clean ones and reused by every later run with the same noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .episodes import Episode, Stream, camera_streams


class _DroppedFrames:
    """The frames of a stream with each pixel zeroed with probability p (computed when read)."""

    def __init__(self, frames, p: float, seed: int, camera: int = 0):
        self.frames, self.p, self.seed, self.camera = frames, p, seed, camera

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i):
        if isinstance(i, slice):  # as a list of frames slices (Episode.prefix)
            return [self[k] for k in range(*i.indices(len(self)))]
        i = int(i)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} of {len(self)}")
        frame = np.asarray(self.frames[i])
        rng = np.random.default_rng([self.seed, i, self.camera] if self.camera else [self.seed, i])
        keep = rng.random(frame.shape[:2]) >= self.p  # a pixel is zeroed in all its channels
        return frame * (keep[..., None] if frame.ndim == 3 else keep).astype(frame.dtype)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def pixel_dropout(episode: Episode, p: float, seed: int) -> Episode:
    """A copy of ``episode`` whose camera frames (``frames`` and every further camera, ``frames.NAME``) have each
    pixel zeroed with probability ``p``, each camera with its own draw."""
    cameras = camera_streams(episode.streams)
    if p <= 0 or not cameras:
        return episode
    streams = dict(episode.streams)
    for k, name in enumerate(cameras):
        s = streams[name]
        streams[name] = Stream(s.modality, s.times, _DroppedFrames(s.data, p, seed, k), s.rate, s.columns)
    return dataclasses.replace(episode, id=f"{episode.id}~pixel-dropout-{p:g}-{seed}", streams=streams)
