"""The writer of the on-disk episode format (read and checked by ``dataformat``): each episode's folder written
atomically with the sha256 of its files, then the data set's manifest, and the refusal to write into a folder that
holds other things.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
import wave
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .dataformat import EPISODE_FILE, FORMAT, FORMAT_VERSION, MANIFEST, NAME, _sha256, read_manifest
from .episodes import Episode, Stream, modality_problem, storage_of
from .errors import DataError, cut, shown


def _write_times_csv(
    path: Path, times: np.ndarray, rows: np.ndarray | None = None, columns: list[str] | None = None
) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t", *(columns or [])])
        for i, t in enumerate(times):
            writer.writerow([repr(float(t)), *([repr(float(v)) for v in rows[i]] if rows is not None else [])])


def _write_stream(folder: Path, stream: Stream) -> dict[str, Any]:
    problem = modality_problem(stream.modality)
    if problem:
        raise DataError(problem)
    kind = storage_of(stream.modality)
    times = np.asarray(stream.times, dtype=np.float64)
    entry: dict[str, Any] = {"modality": stream.modality, "storage": kind}
    if kind == "images":
        from PIL import Image

        if len(stream.data) != len(times):
            raise DataError(
                f"stream '{stream.modality}': {len(stream.data)} frames and {len(times)} times; give "
                "each frame its time"
            )
        sub = folder / stream.modality
        sub.mkdir()
        for i, frame in enumerate(stream.data):
            frame = np.asarray(frame)
            if frame.dtype != np.uint8 and (
                frame.dtype.kind not in "iub" or frame.size and (frame.min() < 0 or frame.max() > 255)
            ):
                raise DataError(
                    f"stream '{stream.modality}': frame {i} has {frame.dtype} pixels"
                    f"{' from %g to %g' % (frame.min(), frame.max()) if frame.size else ''}; "
                    "frames are stored as 8-bit pixels 0-255 (scale 0-1 images by 255 and make them uint8)"
                )
            # level 3: files as small as level 6's (61 vs 60 KB a 224 px sim frame), encoded 2.8x faster
            Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(sub / f"{i:06d}.png", compress_level=3)
        _write_times_csv(folder / f"{stream.modality}.csv", times)
        entry.update(dir=stream.modality, times=f"{stream.modality}.csv", count=len(times))
    elif kind == "wav":
        rate = int(round(stream.rate or 16000))
        pcm = np.clip(np.asarray(stream.data, dtype=np.float32), -1, 1)
        with wave.open(str(folder / f"{stream.modality}.wav"), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(rate)
            w.writeframes(np.round(pcm * 32767).astype("<i2").tobytes())
        entry.update(file=f"{stream.modality}.wav", start=float(times[0]) if len(times) else 0.0, rate=rate)
    elif kind == "records":
        with open(folder / f"{stream.modality}.jsonl", "w") as f:
            for t, record in zip(times, stream.data):
                f.write(json.dumps({"t": float(t), **record}, sort_keys=True) + "\n")
        entry.update(file=f"{stream.modality}.jsonl")
    else:
        values = np.asarray(stream.data, dtype=np.float64)
        if values.ndim > 2:
            raise DataError(
                f"stream '{stream.modality}': rows of shape {values.shape[1:]} are not a table of channels "
                "(frames? name a camera's stream frames or frames.QUALIFIER)"
            )
        values = values.reshape(len(times), -1)
        columns = stream.columns or [f"c{i}" for i in range(values.shape[1])]
        _write_times_csv(folder / f"{stream.modality}.csv", times, values, columns)
        entry.update(file=f"{stream.modality}.csv", columns=columns)
    return entry


def write_episode(root: Path, episode: Episode) -> dict[str, str]:
    """Write one episode under ``root/episodes/<id>``; atomic: a failure leaves nothing behind.

    Returns the sha256 of every written file, keyed by its path relative to the episode folder.
    """
    final = root / "episodes" / episode.id
    if final.exists():
        raise DataError(f"episode '{episode.id}' already exists in {root}")
    if episode.onset is not None and not (math.isfinite(episode.onset) and episode.onset >= 0):  # unreadable later
        raise DataError(
            f"episode '{episode.id}': onset {episode.onset} must be a finite number of seconds >= 0 from its start"
        )
    for name, s in episode.streams.items():
        if name != s.modality:  # the folder is the stream's modality: two names for one folder would collide
            raise DataError(
                f"episode '{episode.id}': the stream under the name '{name}' has the modality "
                f"'{s.modality}'; a stream is stored under its modality's name"
            )
    tmp = root / "episodes" / f".tmp-{episode.id}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        streams = {name: _write_stream(tmp, s) for name, s in episode.streams.items()}
        doc: dict[str, Any] = {
            "id": episode.id,
            "label": episode.label,
            "onset": episode.onset,
            "group": episode.group,
            "meta": episode.meta,
            "streams": streams,
        }
        if episode.labels:
            doc["labels"] = list(episode.labels)
        (tmp / EPISODE_FILE).write_text(json.dumps(doc, indent=1, sort_keys=True))
        sums = {p.relative_to(tmp).as_posix(): _sha256(p) for p in sorted(tmp.rglob("*")) if p.is_file()}
        tmp.rename(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return sums


def check_out_folder(out: Path) -> None:
    """Refuse to write a data set into a folder the user keeps other things in: ``out`` must be new, empty,
    an fw data set, or one that a write left unfinished (nothing but its ``episodes/`` folder)."""
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise DataError(f"{out} is a file, not a folder; choose a new folder for the data set")
    if (out / MANIFEST).is_file():
        return
    others = [p.name for p in out.iterdir() if p.name not in ("episodes", f".{MANIFEST}.tmp")]
    if others:
        raise DataError(
            f"{out} is not empty and not an fw data set (it holds {cut(', '.join(sorted(others)[:5]), 80)}"
            f"{', ...' if len(others) > 5 else ''}); choose a new or empty folder: fw writes nothing there"
        )


def _class_name(text: Any, what: str) -> None:
    """Refuse what the reader would refuse as a class name (``../x``, ``a/b``: it also names files and metrics)."""
    if not isinstance(text, str) or not NAME.fullmatch(text):
        raise DataError(
            f"{what} {shown(text, 60)} is not a class name: letters, digits, _ . - and spaces, starting "
            "with a letter, digit or _ (no '/', '\\' or '..' path)"
        )


class DatasetWriter:
    """Writes episodes one by one, then the manifest (atomically) on ``close``.

    With ``append``, an existing data set is extended (its manifest is rewritten on close);
    with ``classes=None``, the classes are the labels of the episodes added, after the ``known`` ones (an importer's
    declared order), and the safe class is one of them. Every class name is one the reader accepts."""

    def __init__(
        self,
        root: str | Path,
        name: str,
        classes: Iterable[str] | None,
        safe_class: str,
        info: dict[str, Any] | None = None,
        append: bool = False,
        known: Iterable[str] = (),
    ):
        self.root = Path(root)
        self.name, self.safe_class = name, safe_class
        self.open_classes = classes is None
        self.classes = list(dict.fromkeys(classes if classes is not None else known))
        for c in [safe_class, *self.classes]:
            _class_name(c, "the class")
        if not self.open_classes and safe_class not in self.classes:
            raise DataError(f"the safe class '{safe_class}' is not one of the classes {self.classes}")
        self.info = info or {}
        self.entries: list[dict[str, Any]] = []
        self.modalities: set[str] = set()
        if (self.root / MANIFEST).exists():
            if not append:
                raise DataError(f"{self.root} already holds a data set ({MANIFEST}); choose an empty folder")
            old = read_manifest(self.root)
            self.name, self.safe_class = old.get("name", name), old["safe_class"]
            self.classes = list(dict.fromkeys([*old["classes"], *self.classes]))
            self.entries = list(old["episodes"])
            self.modalities = set(old.get("modalities", []))
            self.info = {
                k: v
                for k, v in old.items()
                if k not in ("format", "version", "name", "classes", "safe_class", "modalities", "created", "episodes")
            }
        (self.root / "episodes").mkdir(parents=True, exist_ok=True)

    def add(self, episode: Episode, extra: dict[str, Any] | None = None) -> None:
        for label in episode.label_set:
            _class_name(label, f"episode '{episode.id}': the label")
        if episode.label not in self.classes:
            if not self.open_classes:
                raise DataError(f"episode '{episode.id}' has label '{episode.label}', not one of {self.classes}")
            self.classes.append(episode.label)
        sums = write_episode(self.root, episode)
        self.modalities.update(s.modality for s in episode.streams.values())
        self.entries.append(
            {
                "id": episode.id,
                "label": episode.label,
                "group": episode.group,
                "files": sums,
                **({"labels": list(episode.labels)} if episode.labels else {}),
                **(extra or {}),
            }
        )

    def close(self) -> Path:
        if (
            self.safe_class not in self.classes
        ):  # it labels the steps before an onset, whether or not a safe episode came
            self.classes.insert(0, self.safe_class)
        manifest = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "name": self.name,
            "classes": self.classes,
            "safe_class": self.safe_class,
            "modalities": sorted(self.modalities),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **self.info,
            "episodes": sorted(self.entries, key=lambda e: e["id"]),
        }
        tmp = self.root / f".{MANIFEST}.tmp"
        tmp.write_text(json.dumps(manifest, indent=1))
        tmp.replace(self.root / MANIFEST)
        return self.root / MANIFEST

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, *_: Any) -> None:
        if exc_type is None:
            self.close()
