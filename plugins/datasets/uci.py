"""The UCI "Robot Execution Failures" data set (Seabra Lopes & Camarinha-Matos, 1999).

Each of the five files (LP1-LP5) holds examples of a class line followed by 15 rows of
``Fx Fy Fz Tx Ty Tz``, sampled at regular intervals over 315 ms after a failure was
detected; examples are separated by blank lines. Every example becomes an episode with one
``wrench`` stream. Some recordings repeat within and across files, so each episode's group
is a digest of its measurements: identical recordings share a group and never straddle a
train/test split.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from pydantic import Field, field_validator

from fw.framework.dataformat import read_text
from fw.framework.episodes import DataPreview, Episode, EpisodeSet, Stream
from fw.framework.errors import DataError
from fw.framework.contract import Config, hookimpl

CHANNELS = ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
WINDOW_S = 0.315
PROBLEMS = ("lp1", "lp2", "lp3", "lp4", "lp5")


class UciConfig(Config):
    root: str = Field(
        "../../shared/data/uci-robot-execution-failures",
        description="folder holding lpN.data.txt (relative to the study file)",
    )
    problems: list[str] = Field(default_factory=lambda: ["lp1"], description="any of lp1..lp5")
    safe_class: str = Field("normal", description="the class that counts as no anomaly")

    @field_validator("problems")
    @classmethod
    def _known(cls, value: list[str]) -> list[str]:
        value = [v.lower() for v in value]
        for v in value:
            if v not in PROBLEMS:
                raise ValueError(f"unknown problem {v!r}; choose from {', '.join(PROBLEMS)}")
        if not value:
            raise ValueError("name at least one problem")
        return value


def parse(text: str, source: str) -> list[tuple[str, np.ndarray]]:
    """(class, 15 x 6 array) of every example in one LPn file."""
    examples: list[tuple[str, np.ndarray]] = []
    label: str | None = None
    rows: list[list[float]] = []

    def close(lineno: int) -> None:
        nonlocal label, rows
        if label is None:
            return
        if not rows:
            raise DataError(f"{source}: line {lineno}: class '{label}' has no measurements")
        examples.append((label, np.array(rows, dtype=np.float64)))
        label, rows = None, []

    for lineno, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        try:
            values = [float(v) for v in fields]
        except ValueError:
            close(lineno)
            if len(fields) != 1:
                raise DataError(f"{source}: line {lineno}: expected a class name, got {line.strip()!r}") from None
            label = fields[0]
            continue
        if label is None:
            raise DataError(f"{source}: line {lineno}: measurements before any class line")
        if len(values) != len(CHANNELS):
            raise DataError(
                f"{source}: line {lineno}: expected {len(CHANNELS)} values (Fx Fy Fz Tx Ty Tz), got {len(values)}"
            )
        if not np.isfinite(values).all():
            raise DataError(f"{source}: line {lineno}: a measurement is NaN or infinite ({line.strip()!r})")
        rows.append(values)
    close(lineno + 1 if text else 1)
    return examples


class UciRobotFailures:
    """UCI Robot Execution Failures LP1-LP5: force/torque after a failure, one wrench stream per episode."""

    def __init__(self, config: UciConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> None:
        return None  # it reads the UCI files, which only the user has

    def open(self, base_dir: Path) -> EpisodeSet:
        root = Path(self.config.root).expanduser()
        root = root if root.is_absolute() else (base_dir / root).resolve()
        episodes: list[Episode] = []
        digest = hashlib.sha256()
        for problem in self.config.problems:
            path = root / f"{problem}.data.txt"
            if not path.is_file():
                raise DataError(
                    f"UCI file {path} not found; set data.params.root to the folder that holds "
                    f"{problem}.data.txt (relative paths are relative to the study file)"
                )
            text = read_text(path)
            digest.update(text.encode())
            for i, (label, values) in enumerate(parse(text, path.name)):
                times = np.linspace(0.0, WINDOW_S, len(values))
                group = hashlib.sha1(values.tobytes()).hexdigest()[:12]
                episodes.append(
                    Episode(
                        f"{problem}-{i:03d}",
                        label,
                        {"wrench": Stream("wrench", times, values, columns=list(CHANNELS))},
                        onset=0.0,
                        group=group,
                        meta={"problem": problem},
                    )
                )
        labels = sorted({e.label for e in episodes})
        safe = self.config.safe_class
        classes = ([safe] if safe in labels else []) + [c for c in labels if c != safe]
        return EpisodeSet(
            "uci-" + "+".join(self.config.problems), classes, safe, episodes, digest.hexdigest()[:16], root=root
        )

    def preview(self, base_dir: Path) -> DataPreview:
        return DataPreview.of(self.open(base_dir))  # five small text files: reading them is the preview


@hookimpl
def fw_register(registry):
    registry.add("dataset", "uci-robot-failures", UciRobotFailures, config=UciConfig, tags={"modality": ("wrench",)})
