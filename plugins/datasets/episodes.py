"""The on-disk episode format as a data source: ``data: {source: episodes, params: {path: DIR}}``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pydantic import Field, field_validator

from fw.framework.contract import Config, hookimpl
from fw.framework.episodes import DataPreview, EpisodeSet
from fw.framework.dataformat import open_dataset, preview_dataset, read_manifest
from fw.framework.errors import DataError


class EpisodesConfig(Config):
    path: str = Field(description="folder with dataset.json (relative to the study file)")
    classes: list[str] | None = Field(
        None,
        min_length=2,
        description="only the episodes of these classes (the safe "
        "class among them: it labels the steps before an onset); none: every class",
    )

    @field_validator("classes")
    @classmethod
    def _distinct(cls, v: list[str] | None) -> list[str] | None:
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"a class is named twice: {sorted(c for c in set(v) if v.count(c) > 1)[0]}")
        return v


class EpisodesSource:
    """Episodes in fw's on-disk format (written by fw data simulate / fw data import)."""

    def __init__(self, config: EpisodesConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, str]:
        return {"path": "example"}  # the conformance suite's example set, beside base_dir

    def _root(self, base_dir: Path) -> Path:
        path = Path(self.config.path).expanduser()
        return path if path.is_absolute() else base_dir / path

    def _kept(self, where: str, classes: list[str], safe_class: str | None) -> list[str] | None:
        """The classes ``classes:`` keeps, in the set's order (None: every one), checked against the set's."""
        wanted = self.config.classes
        if wanted is None:
            return None
        unknown = [c for c in wanted if c not in classes]
        if unknown:
            raise DataError(
                f"data.params.classes: {where} has no class '{unknown[0]}' (its classes: {', '.join(classes)})"
            )
        if safe_class is not None and safe_class not in wanted:
            raise DataError(
                f"data.params.classes must keep the safe class '{safe_class}': it labels every step before an onset"
            )
        return [c for c in classes if c in wanted]

    def open(self, base_dir: Path) -> EpisodeSet:
        data = open_dataset(self._root(base_dir))
        kept = self._kept(str(data.root or data.name), data.classes, data.safe_class)
        if kept is None:
            return data
        # the fingerprint stays the set's: an episode's cached features do not depend on which others are kept
        return dataclasses.replace(data, classes=kept, episodes=[e for e in data.episodes if e.label in kept])

    def preview(self, base_dir: Path) -> DataPreview:
        found = preview_dataset(self._root(base_dir))
        classes = read_manifest(self._root(base_dir)).get("classes") or sorted(set(found.labels))
        kept = self._kept(found.where, [str(c) for c in classes], found.safe_class)
        if kept is None:
            return found
        keep = [label in kept for label in found.labels]
        return dataclasses.replace(
            found,
            labels=[x for x, k in zip(found.labels, keep) if k],
            groups=None if found.groups is None else [g for g, k in zip(found.groups, keep) if k],
        )


@hookimpl
def fw_register(registry):
    registry.add("dataset", "episodes", EpisodesSource, config=EpisodesConfig, tags={"modality": "any"})
