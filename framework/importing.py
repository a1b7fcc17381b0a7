"""Importers: a robot's own recordings into fw's episode format (`fw data import NAME ...`).

An importer is a component of kind ``importer`` (the ``Importer`` interface of
``fw.framework.contract``: ``add_arguments(parser)``, ``episodes(args)``, ``safe_class``), and
:func:`import_episodes` writes its episodes: each episode atomically, and when any episode fails, the episodes this import already wrote are removed again and the manifest is left
as it was. What an importer changed on the way (``meta['import_notes']``: channels folded, audio resampled)
is told through ``notes`` — nothing half-written.
"""

from __future__ import annotations

import csv
import os
import io
import math
import re
import shutil
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np
import yaml
from pydantic import BaseModel, ValidationError

from .episodes import Episode
from .dataformat import MANIFEST, read_manifest, read_text
from .datawriter import DatasetWriter, check_out_folder
from .errors import DataError


def load_map(path: Path, model: type[BaseModel]) -> Any:
    """An importer's YAML map file (rosbag topics, HDF5 arrays) as ``model``, read within fw's YAML bounds
    (as a study file is): a missing file, bad YAML or a wrong field is one DataError line per mistake."""
    from .studyfile import parse_yaml, study_error, yaml_problem

    if not path.is_file():
        raise DataError(f"map file {path} not found")
    try:
        raw = parse_yaml(path.read_text())
    except yaml.YAMLError as exc:
        raise DataError(f"{path}: {yaml_problem(exc)}") from None
    try:
        return model.model_validate(raw or {})
    except ValidationError as exc:
        raise DataError(str(study_error(path, exc, model=model))) from None


@dataclass
class LabelRow:
    """One row of a labels CSV: its line, the episode it names, its label and onset, and every cell (stripped)."""

    line: int
    key: str
    label: str
    onset: float | None
    cells: dict[str, str]


def needs(module: str, what: str) -> Any:
    """``module`` imported, for ``what``; installed without fw's ``import`` extra, one line saying how to add it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        package = module.split(".")[0]
        raise DataError(
            f"{what} needs the package '{PACKAGES.get(package, package)}', which is not installed: "
            "pip install 'fw[import]'"
        ) from None


PACKAGES = {"av": "av (PyAV)", "rosbags": "rosbags", "h5py": "h5py", "pyarrow": "pyarrow"}


def onset_seconds(text: str | None, where: str) -> float | None:
    """An onset as given (a CSV cell, ``--onset``): None when empty, else a finite number of seconds >= 0."""
    if text is None or str(text).strip() == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise DataError(f"{where}: onset {text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value < 0:
        raise DataError(f"{where}: onset {text!r} must be a finite number of seconds >= 0")
    return value


def read_labels(path: Path, keys: tuple[str, ...], need_label: bool = True) -> list[LabelRow]:
    """A labels CSV (UTF-8, a header line; an episode column — the first of ``keys`` that a row fills —, ``label``
    and an optional ``onset`` in seconds), the one reader of every importer. Refused in one line naming the file
    (and the line): no such file, no ``label`` column, an onset that is not a finite number of seconds >= 0, and
    with ``need_label`` a row without a label."""
    if not path.is_file():
        raise DataError(f"labels {path}: no such file")
    with io.StringIO(read_text(path), newline="") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in reader.fieldnames or [] if h]
        if "label" not in header:
            raise DataError(
                f"{path.name}: needs a header line with a 'label' column and one of {', '.join(keys)} "
                f"(it has: {', '.join(header) or 'nothing'})"
            )
        out = []
        for n, raw in enumerate(reader, 2):
            cells = {k.strip(): (v or "").strip() for k, v in raw.items() if k and isinstance(v, (str, type(None)))}
            if not any(cells.values()):
                continue
            where = f"{path.name} line {n}"
            if need_label and not cells.get("label"):
                raise DataError(f"{where}: no label")
            key = next((cells[k] for k in keys if cells.get(k)), "")
            out.append(LabelRow(n, key, cells.get("label", ""), onset_seconds(cells.get("onset"), where), cells))
    return out


def episode_id(text: str) -> str:
    """A folder-safe episode id from a file name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-.") or "episode"


def import_episodes(
    out: Path,
    episodes: Iterable[Episode],
    safe_class: str,
    source: str,
    notes: Callable[[str], None] | None = None,
    classes: Iterable[str] = (),
) -> list[str]:
    """Write every episode into the data set at ``out`` (created or extended); all or nothing. ``classes``: the
    order of the classes the recordings declare (the labels the episodes bring follow them).

    Nothing the user had is removed: on a failure only what this import created goes (its episodes, and
    the folders it made), and a folder that holds other things than an fw data set is refused up front."""
    out = Path(out)
    check_out_folder(out)
    made = next((p for p in (out, *out.parents)[::-1] if not p.exists()), None)  # the first folder this import makes
    out.mkdir(parents=True, exist_ok=True)
    with _folder_lock(out):  # two imports into one set at once: the second reads the manifest the first wrote
        return _import_locked(out, episodes, safe_class, source, notes, classes, made)


@contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """``folder`` for this process alone while it is held (a lock on the folder itself: nothing is written in it)."""
    import fcntl

    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _import_locked(
    out: Path,
    episodes: Iterable[Episode],
    safe_class: str,
    source: str,
    notes: Callable[[str], None] | None,
    classes: Iterable[str],
    made: Path | None,
) -> list[str]:
    existed = (out / MANIFEST).exists()
    manifest = read_manifest(out) if existed else None
    taken = {e["id"] for e in manifest["episodes"]} if manifest else set()
    streams = set(manifest.get("modalities") or []) if manifest and manifest["episodes"] else None
    where = f"the set at {out} has"
    had_episodes = (out / "episodes").exists()
    written: list[str] = []
    try:
        writer = DatasetWriter(out, out.name, None, safe_class, info={"source": source}, append=True, known=classes)
        for ep in episodes:
            if streams is None:
                streams, where = set(ep.streams), f"episode '{ep.id}', imported before it, has"
            elif set(ep.streams) != streams:  # fw data check would call the episodes without a stream bad
                raise DataError(
                    f"episode '{ep.id}' has the streams {', '.join(sorted(ep.streams))}; {where} "
                    f"{', '.join(sorted(streams))}: every episode of a set has the same streams (import "
                    "into another folder, or choose the same cameras and streams)"
                )
            if ep.id in taken or ep.id in written:
                raise DataError(f"episode '{ep.id}' is already in {out}; give it another id")
            writer.add(ep)
            written.append(ep.id)
            if notes:
                for line in ep.meta.get("import_notes", []):
                    notes(line)
        if not written:
            raise DataError("nothing to import")
        writer.close()
    except BaseException:
        for eid in written:
            shutil.rmtree(out / "episodes" / eid, ignore_errors=True)
        if made is not None:
            shutil.rmtree(made, ignore_errors=True)
        elif not had_episodes and (out / "episodes").is_dir() and not any((out / "episodes").iterdir()):
            (out / "episodes").rmdir()
        raise
    return written


def relative(times_ns: list[int] | np.ndarray, t0_ns: int) -> np.ndarray:
    """Nanosecond stamps as float seconds from the episode start."""
    return (np.asarray(times_ns, dtype=np.int64) - np.int64(t0_ns)) / 1e9
