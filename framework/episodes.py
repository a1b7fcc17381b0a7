"""The data model: episodes, their streams and modalities, the sets a dataset plugin yields, and what a data
source holds (its preview). How episodes are stored on disk is ``dataformat.py``.

Every stream keeps its own timestamps (seconds from the episode start): sensors are
asynchronous, and aligning them is a fusion's job.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .errors import shown


# How each modality is stored; a modality not named here is a numeric table. A second sensor of a kind is named
# KIND.QUALIFIER (``frames.workspace``: a second camera's frames) and is stored, read and encoded as its kind.
STORAGE = {"frames": "images", "audio": "wav", "symbols": "records", "gripper": "table", "wrench": "table"}
MODALITIES = tuple(STORAGE)


# a modality: KIND, or KIND.QUALIFIER for a second sensor of a kind; both one folder name each (a stream is stored
# as KIND.QUALIFIER/ or KIND.QUALIFIER.csv inside its episode's folder)
MODALITY = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_\-]{0,49}(\.[A-Za-z0-9_][A-Za-z0-9_\-]{0,49})?")


def modality_problem(modality: Any) -> str | None:
    """Why ``modality`` cannot name a stream, or None."""
    if not isinstance(modality, str) or not MODALITY.fullmatch(modality):
        return (
            f"modality {shown(modality, 60)} is not KIND or KIND.QUALIFIER (letters, digits, _ and -, e.g. frames, "
            "wrench, frames.workspace)"
        )
    kind = kind_of(modality)
    if kind != kind.lower() and kind.lower() in STORAGE:
        return f"modality {modality!r}: write its kind in lower case ({kind.lower()})"
    return None


def kind_of(modality: str) -> str:
    """The kind of sensor a modality is: ``frames.workspace`` (a second camera) is ``frames``."""
    return modality.split(".", 1)[0]


def closest(base_times: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the reading of ``times`` (sorted) closest in time to every base observation (the earlier on a tie)."""
    if len(times) == 0:
        raise ValueError("a stream without readings cannot complement the base stream")
    right = np.clip(np.searchsorted(times, base_times), 0, len(times) - 1)
    left = np.clip(right - 1, 0, len(times) - 1)
    return np.where(np.abs(times[left] - base_times) <= np.abs(times[right] - base_times), left, right)


def settled(times: Any, t0: float, after_s: float) -> np.ndarray:
    """Which of ``times`` lie at least ``after_s`` seconds after ``t0``, a stream's first time: the scene is set by
    then (a camera's first frames may come before it), and the first of them is the stream's reference step."""
    return np.asarray(times, np.float64) >= t0 + after_s - 1e-9


def settled_index(times: Any, after_s: float) -> int:
    """The index of a stream's reference step: the first :func:`settled` one, else the last."""
    times = np.asarray(times, np.float64)
    later = np.flatnonzero(settled(times, times[0], after_s))
    return int(later[0]) if len(later) else len(times) - 1


def camera_streams(names: Iterable[str]) -> list[str]:
    """The camera streams among ``names`` (kind ``frames``): the camera ``frames`` first, then the further ones
    (``frames.NAME``) by name."""
    return sorted({n for n in names if kind_of(n) == "frames"}, key=lambda n: (n != "frames", n))


def storage_of(modality: str) -> str:
    return STORAGE.get(kind_of(modality), "table")


@dataclass
class Stream:
    """The timestamped observations of one modality.

    ``data`` is, by storage: images — a sequence of H x W x 3 uint8 frames; wav — float32
    samples in [-1, 1] (``rate`` the sample rate, ``times`` derived); table — a T x D float
    array with ``columns``; records — a list of dicts (one per timestamp).
    """

    modality: str
    times: np.ndarray
    data: Any
    rate: float | None = None
    columns: list[str] | None = None

    @staticmethod
    def audio(samples: np.ndarray, rate: float, start: float = 0.0, modality: str = "audio") -> "Stream":
        samples = np.asarray(samples, dtype=np.float32)
        return Stream(modality, start + np.arange(len(samples)) / float(rate), samples, rate=float(rate))

    def __len__(self) -> int:
        return len(self.times)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0

    @property
    def nominal_rate(self) -> float | None:
        if self.rate:
            return self.rate
        if len(self.times) < 2:
            return None
        return float(1.0 / np.median(np.diff(self.times)))


class LazyStream(Stream):
    """A stream whose data and times are read from disk on first use."""

    def __init__(self, modality: str, loader: Callable[[], Stream]):  # noqa: D401 - dataclass init bypassed
        self.modality = modality
        self._loader = loader
        self._loaded: Stream | None = None

    def _get(self) -> Stream:
        if self._loaded is None:
            self._loaded = self._loader()
        return self._loaded

    times = property(lambda self: self._get().times)  # a field of Stream, read lazily
    data = property(lambda self: self._get().data)  # a field of Stream, read lazily
    rate = property(lambda self: self._get().rate)  # a field of Stream, read lazily
    columns = property(lambda self: self._get().columns)  # a field of Stream, read lazily


@dataclass
class Episode:
    """One execution of a task: its streams, label and (optionally) anomaly onset time."""

    id: str
    label: str
    streams: dict[str, Stream]
    onset: float | None = None
    group: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    # several anomalies at once: every class that happened (``label``, the first of them, is one of these);
    # None: the one ``label``
    labels: list[str] | None = None

    @property
    def label_set(self) -> list[str]:
        """Every class the episode is labelled with (one, or several for simultaneous anomalies)."""
        return list(self.labels) if self.labels else [self.label]

    def step_labels(self, times: np.ndarray, safe_class: str) -> list[str]:
        """Per-step labels: the safe class before the onset, the episode's class from it on."""
        if self.label == safe_class or self.onset is None:
            return [self.label] * len(times)
        return [self.label if t >= self.onset else safe_class for t in np.asarray(times)]

    def prefix(self, until: float) -> "Episode":
        """What the sensors had given by time ``until``: every stream cut there, the label what had happened by then
        (the safe class before the onset is set by the caller through ``label``)."""
        streams = {}
        for name, s in self.streams.items():
            times = np.asarray(s.times)
            n = max(1, int(np.searchsorted(times, until, side="right")))
            kind = storage_of(s.modality)
            if kind == "wav":
                streams[name] = Stream.audio(
                    np.asarray(s.data)[:n], s.rate or 16000, float(times[0]) if len(times) else 0.0, s.modality
                )
            else:
                data = s.data[:n] if kind != "table" else np.asarray(s.data)[:n]
                streams[name] = Stream(s.modality, times[:n], data, s.rate, s.columns)
        return Episode(
            f"{self.id}@{until:.3f}",
            self.label,
            streams,
            self.onset if self.onset is not None and self.onset <= until else None,
            self.group,
            self.meta,
        )

    @property
    def duration(self) -> float:
        ends = [s.times[-1] for s in self.streams.values() if len(s.times)]
        starts = [s.times[0] for s in self.streams.values() if len(s.times)]
        return float(max(ends) - min(starts)) if ends else 0.0


def content_digest(episode: Episode) -> str:
    """What the sensors recorded, as a digest: every stream's name, times and data (not the id, label or group), so
    a repeated recording gives the same digest."""
    digest = hashlib.sha1()
    for name in sorted(episode.streams):
        stream = episode.streams[name]
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(np.asarray(stream.times, np.float64)).tobytes())
        data = stream.data
        if isinstance(data, np.ndarray):
            digest.update(np.ascontiguousarray(data).tobytes())
        elif len(data) and isinstance(data[0], np.ndarray):  # frames
            for frame in data:
                digest.update(np.ascontiguousarray(frame).tobytes())
        else:  # records
            digest.update(json.dumps(list(data), sort_keys=True, default=str).encode())
    return digest.hexdigest()


@dataclass
class EpisodeSet:
    """What a dataset plugin yields: episodes (possibly lazy), their classes, and any bad ones."""

    name: str
    classes: list[str]
    safe_class: str
    episodes: list[Episode]
    fingerprint: str
    problems: list[tuple[str, str]] = field(default_factory=list)
    root: Path | None = None

    @property
    def labels(self) -> list[str]:
        return [e.label for e in self.episodes]

    @property
    def groups(self) -> list[str] | None:
        groups = [e.group for e in self.episodes]
        return None if any(g is None for g in groups) else [g for g in groups if g is not None]

    def without_repeats(self) -> tuple["EpisodeSet", list[str]]:
        """The set without its repeated recordings (the first of identical ones kept), and the ids dropped."""
        seen: set[str] = set()
        kept, dropped = [], []
        for episode in self.episodes:
            digest = content_digest(episode)
            if digest in seen:
                dropped.append(episode.id)
            else:
                seen.add(digest)
                kept.append(episode)
        return EpisodeSet(
            self.name, self.classes, self.safe_class, kept, self.fingerprint, self.problems, self.root
        ), dropped


@dataclass
class DataPreview:
    """What a data source holds, known without reading its episodes (for `fw validate`): a dataset
    component may offer ``preview(base_dir) -> DataPreview``; `fw run` checks the same from the episodes."""

    where: str  # the folder or name, for messages
    labels: list[str]  # one per episode
    groups: list[str] | None  # one per episode, or None
    modalities: set[str]  # the modalities every episode has
    safe_class: str | None = None  # when known (the unknown-anomaly protocol holds out anomaly classes only)

    @staticmethod
    def of(data: "EpisodeSet") -> "DataPreview":
        common = (
            set.intersection(*({s.modality for s in e.streams.values()} for e in data.episodes))
            if data.episodes
            else set()
        )
        return DataPreview(str(data.root or data.name), data.labels, data.groups, common, data.safe_class)


# ---- checking ----------------------------------------------------------------------------


def summarize(episodes: EpisodeSet) -> dict[str, Any]:
    """Episodes per class, durations, and per-modality counts and rates."""
    per_class = {c: 0 for c in episodes.classes}
    durations: list[float] = []
    rates: dict[str, list[float]] = {}
    lengths: dict[str, list[int]] = {}
    for ep in episodes.episodes:
        per_class[ep.label] = per_class.get(ep.label, 0) + 1
        durations.append(ep.duration)
        for s in ep.streams.values():
            rate = s.nominal_rate
            if rate:
                rates.setdefault(s.modality, []).append(rate)
            lengths.setdefault(s.modality, []).append(len(s))
    d = np.array(durations or [0.0])
    return {
        "name": episodes.name,
        "episodes": len(episodes.episodes),
        "classes": per_class,
        "safe_class": episodes.safe_class,
        "duration_s": {"min": float(d.min()), "mean": float(d.mean()), "max": float(d.max())},
        "modalities": {
            m: {"rate_hz": float(np.median(rates.get(m, [0]))), "mean_length": float(np.mean(v))}
            for m, v in sorted(lengths.items())
        },
        "groups": len(set(episodes.groups)) if episodes.groups else None,
        "bad_episodes": len(episodes.problems),
    }
