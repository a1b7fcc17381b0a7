"""`fw data import hdf5`: HDF5 files as robomimic and many labs write them (h5py), one episode per group.

A robomimic file holds ``data/demo_0``, ``data/demo_1``, ... each with ``obs/<key>`` arrays (N x ...),
``actions`` and attributes. The map file says which group is an episode, which array is which stream,
the clock and where labels come from::

    episodes: data/*                 # the groups that are episodes (a glob on their path; default data/*)
    rate: 20                         # Hz of the rows (robomimic has no timestamps) ...
    # time: obs/timestamp            # ... or an array of seconds (absolute clocks start at 0)
    streams:
      frames:  {key: obs/agentview_image}           # N x H x W x 3 (or N x 3 x H x W), uint8 or floats in [0, 1]
      gripper: {key: obs/robot0_gripper_qpos, columns: [left, right]}
      wrench:  {key: obs/ft_sensor}                 # N x 6: Fx Fy Fz Tx Ty Tz
      audio:   {key: obs/microphone, sample_rate: 16000}   # the episode's samples, 1-D (or N x k: rows in order)
      action:  {key: actions}
    labels:
      attribute: label               # an attribute of the episode group (its text is the label) ...
      onset_attribute: onset         # ... and its onset in seconds
      csv: labels.csv                # or columns episode,label,onset (episode: the group's name, e.g. demo_0)
      default: safe                  # the label of an episode nothing else names (else an error)
    safe_class: safe
"""

from __future__ import annotations

import argparse
import fnmatch
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from pydantic import Field, model_validator

from fw.framework.contract import Config, hookimpl
from fw.framework.episodes import Episode, Stream, storage_of
from fw.framework.errors import DataError
from fw.framework.importing import episode_id, load_map as load_yaml_map, needs, read_labels


class _Strict(Config):
    pass


class ArrayMap(_Strict):
    key: str = Field(description="the array's path inside the episode group, e.g. obs/agentview_image")
    modality: str | None = None
    columns: list[str] | None = Field(None, description="names of a numeric array's columns")
    sample_rate: int | None = Field(None, gt=0, description="audio: samples per second")


class LabelMap(_Strict):
    attribute: str | None = None
    onset_attribute: str | None = None
    csv: str | None = None
    default: str | None = None


class Hdf5Map(_Strict):
    episodes: str = "data/*"
    rate: float | None = Field(None, gt=0, description="rows per second when there is no time array")
    time: str | None = Field(None, description="an array of timestamps in seconds, inside the episode group")
    streams: dict[str, ArrayMap] = Field(min_length=1)
    labels: LabelMap = Field(default_factory=LabelMap)
    safe_class: str = "safe"

    @model_validator(mode="after")
    def _clock(self) -> "Hdf5Map":
        if (self.rate is None) == (self.time is None):
            raise ValueError("give exactly one of 'rate' (rows per second) and 'time' (an array of seconds)")
        return self


def load_map(path: Path) -> Hdf5Map:
    return load_yaml_map(path, Hdf5Map)


def _array(group: Any, key: str, where: str) -> np.ndarray:
    h5py = needs("h5py", "an HDF5 file")
    item = group.get(key)
    if not isinstance(item, h5py.Dataset):
        have = []
        group.visit(lambda name: have.append(name) if isinstance(group[name], h5py.Dataset) else None)
        raise DataError(f"{where}: no array {key}; it has {', '.join(have[:12])}" + (" ..." if len(have) > 12 else ""))
    try:
        return np.asarray(item[()])
    except Exception as exc:
        raise DataError(f"{where}: {key} cannot be read ({str(exc).splitlines()[0]})") from None


def _frames(values: np.ndarray, where: str) -> list[np.ndarray]:
    if values.ndim == 4 and values.shape[1] in (1, 3) and values.shape[-1] not in (1, 3):
        values = values.transpose(0, 2, 3, 1)
    if values.ndim == 3:
        values = values[..., None]
    if values.ndim != 4 or values.shape[-1] not in (1, 3, 4):
        raise DataError(f"{where}: images must be N x H x W x 3 (or N x 3 x H x W), got shape {values.shape}")
    if values.size == 0:
        raise DataError(f"{where}: holds no frames (shape {values.shape}); map a camera array with images in it")
    if values.dtype.kind not in "uif":
        raise DataError(f"{where}: images must be numbers (uint8, or floats in [0, 1]), got {values.dtype}")
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        bad = int(values.size - np.isfinite(values).sum())
        raise DataError(
            f"{where}: {bad} pixel value(s) are NaN or infinite (first in frame "
            f"{int(np.argmin(np.isfinite(values).reshape(len(values), -1).all(axis=1)))}); a frame "
            "would store them as black pixels"
        )
    if values.dtype != np.uint8:
        values = np.clip(np.asarray(values, dtype=np.float64) * (255.0 if values.max() <= 1.0 else 1.0), 0, 255)
        values = values.astype(np.uint8)
    if values.shape[-1] == 1:
        values = np.repeat(values, 3, axis=-1)
    return [np.ascontiguousarray(v[..., :3]) for v in values]


class Hdf5Importer:
    """HDF5 files (robomimic-style: data/demo_N/obs/...), mapped to streams and labels by a YAML map file."""

    def __init__(self, config=None):
        self.config = config
        self.safe_class = "safe"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("files", nargs="+", type=Path, help="HDF5 files (.hdf5, .h5)")
        parser.add_argument("--map", required=True, type=Path, help="YAML map of arrays to streams and of labels")

    def episodes(self, args: argparse.Namespace) -> Iterator[Episode]:
        mapping = load_map(args.map)
        self.safe_class = mapping.safe_class
        for key, spec in mapping.streams.items():
            if (spec.modality or key) == "audio" and not spec.sample_rate:
                raise DataError(f"{args.map}: streams.{key}.sample_rate is required for audio")
        for f in args.files:
            if not f.is_file():
                raise DataError(f"{f}: no such file")
        annotations = self._annotations(mapping, args.map.parent)
        return self._all(args.files, mapping, annotations)

    def _annotations(self, mapping: Hdf5Map, base: Path) -> dict[str, tuple[str, float | None]]:
        if not mapping.labels.csv:
            return {}
        path = Path(mapping.labels.csv)
        path = path if path.is_absolute() else base / path
        return {row.key: (row.label, row.onset) for row in read_labels(path, ("episode",))}

    def _all(self, files: list[Path], mapping: Hdf5Map, annotations: dict) -> Iterator[Episode]:
        h5py = needs("h5py", "an HDF5 file")
        for path in files:
            try:
                handle = h5py.File(path, "r")
            except Exception as exc:
                raise DataError(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0]})") from None
            with handle:
                groups: list[str] = []
                handle.visit(
                    lambda name: (
                        groups.append(name)
                        if isinstance(handle[name], h5py.Group)
                        and name.count("/") == mapping.episodes.count("/")
                        and fnmatch.fnmatchcase(name, mapping.episodes)
                        else None
                    )
                )
                if not groups:
                    raise DataError(f"{path.name}: no group matches episodes: {mapping.episodes}")
                for name in sorted(groups, key=_natural):
                    eid = episode_id(name.split("/")[-1] if len(files) == 1 else f"{path.stem}-{name.split('/')[-1]}")
                    yield self._episode(path, handle[name], name, eid, mapping, annotations)

    def _episode(self, path: Path, group: Any, name: str, eid: str, mapping: Hdf5Map, annotations: dict) -> Episode:
        where = f"{path.name}:{name}"
        streams: dict[str, Stream] = {}
        times = None
        if mapping.time:
            times = np.asarray(_array(group, mapping.time, where), dtype=np.float64).reshape(-1)
            times = times - times[0] if len(times) and times[0] > 1e6 else times
        for key, spec in mapping.streams.items():
            modality = spec.modality or key
            values = _array(group, spec.key, where)
            if storage_of(modality) == "wav":
                streams[modality] = Stream.audio(
                    np.asarray(values, dtype=np.float32).reshape(-1), spec.sample_rate, modality=modality
                )
                continue
            n = len(values)
            t = times if times is not None else np.arange(n) / mapping.rate
            if len(t) != n:
                raise DataError(f"{where}: {spec.key} has {n} rows, the time array {mapping.time} {len(t)}")
            if storage_of(modality) == "images":
                streams[modality] = Stream(modality, t, _frames(values, f"{where}/{spec.key}"))
                continue
            if storage_of(modality) != "table":
                raise DataError(f"{where}: '{key}' as a {modality} stream is not supported (frames, audio or numeric)")
            if values.dtype.kind not in "fiub":
                raise DataError(f"{where}: {spec.key} is not numeric ({values.dtype})")
            table = np.asarray(values, dtype=np.float64).reshape(n, -1)
            columns = spec.columns or (
                ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
                if modality == "wrench" and table.shape[1] == 6
                else [f"{spec.key.split('/')[-1]}{i}" for i in range(table.shape[1])]
            )
            if len(columns) != table.shape[1]:
                raise DataError(
                    f"{where}: streams.{key}.columns names {len(columns)} columns, {spec.key} has {table.shape[1]}"
                )
            streams[modality] = Stream(modality, t, table, columns=list(columns))
        label, onset = self._label(group, name, where, mapping, annotations)
        attrs = {
            k: v.item() if hasattr(v, "item") and np.ndim(v) == 0 else str(v)
            for k, v in group.attrs.items()
            if np.ndim(v) == 0
        }
        return Episode(eid, label, streams, onset=onset, meta={"hdf5": {"file": path.name, "group": name, **attrs}})

    def _label(
        self, group: Any, name: str, where: str, mapping: Hdf5Map, annotations: dict
    ) -> tuple[str, float | None]:
        short = name.split("/")[-1]
        if short in annotations or name in annotations:
            return annotations.get(name) or annotations[short]
        labels = mapping.labels
        if labels.attribute and labels.attribute in group.attrs:
            value = group.attrs[labels.attribute]
            label = value.decode() if isinstance(value, bytes) else str(value)
            onset = group.attrs.get(labels.onset_attribute) if labels.onset_attribute else None
            return label, None if onset is None or not np.isfinite(float(onset)) else float(onset)
        if labels.default is not None:
            return labels.default, None
        source = (
            f"attribute '{labels.attribute}'"
            if labels.attribute
            else f"annotations {labels.csv}"
            if labels.csv
            else "the map (labels: attribute, csv or default)"
        )
        raise DataError(f"{where}: no label in {source}; add one or set labels.default")


def _natural(name: str) -> tuple:
    import re

    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))


@hookimpl
def fw_register(registry):
    registry.add("importer", "hdf5", Hdf5Importer)
