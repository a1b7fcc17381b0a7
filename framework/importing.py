"""Importers: a robot's own recordings into fw's episode format (`fw data import NAME ...`).

An importer is a component of kind ``importer`` whose instance has::

    add_arguments(parser)          # its command-line options
    episodes(args) -> Iterator[Episode]   # the episodes, built fully in memory one at a time
    safe_class                     # the class of episodes without anomaly

and :func:`import_episodes` writes them: each episode atomically, and when any episode
fails, the episodes this import already wrote are removed again and the manifest is left
as it was — nothing half-written.
"""
from __future__ import annotations

import argparse
import re
import shutil
from pathlib import Path
from typing import Any, Iterable, Protocol

import numpy as np

from .episodes import MANIFEST, DatasetWriter, Episode, read_manifest
from .errors import DataError


class Importer(Protocol):
    safe_class: str  # the class of episodes without anomaly, known once ``episodes`` has returned

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def episodes(self, args: argparse.Namespace) -> Iterable[Episode]:
        """Validate the arguments now; build each episode when the iterator reaches it."""


def episode_id(text: str) -> str:
    """A folder-safe episode id from a file name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-.") or "episode"


def import_episodes(out: Path, episodes: Iterable[Episode], safe_class: str, source: str) -> list[str]:
    """Write every episode into the data set at ``out`` (created or extended); all or nothing."""
    out = Path(out)
    existed = (out / MANIFEST).exists()
    taken = {e["id"] for e in read_manifest(out)["episodes"]} if existed else set()
    writer = DatasetWriter(out, out.name, None, safe_class, info={"source": source}, append=True)
    written: list[str] = []
    try:
        for ep in episodes:
            if ep.id in taken or ep.id in written:
                raise DataError(f"episode '{ep.id}' is already in {out}; give it another id")
            writer.add(ep)
            written.append(ep.id)
    except BaseException:
        for eid in written:
            shutil.rmtree(out / "episodes" / eid, ignore_errors=True)
        if not existed:
            shutil.rmtree(out, ignore_errors=True)
        raise
    if not written:
        raise DataError("nothing to import")
    writer.close()
    return written


def relative(times_ns: list[int] | np.ndarray, t0_ns: int) -> np.ndarray:
    """Nanosecond stamps as float seconds from the episode start."""
    return (np.asarray(times_ns, dtype=np.int64) - np.int64(t0_ns)) / 1e9
