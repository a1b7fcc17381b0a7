"""The on-disk episode format as a data source: ``data: {source: episodes, params: {path: DIR}}``."""
from __future__ import annotations

from pathlib import Path

from pydantic import Field

from fw.framework.contract import Config, hookimpl
from fw.framework.episodes import DataPreview, EpisodeSet
from fw.framework.dataformat import open_dataset, preview_dataset


class EpisodesConfig(Config):
    path: str = Field(description="folder with dataset.json (relative to the study file)")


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

    def open(self, base_dir: Path) -> EpisodeSet:
        return open_dataset(self._root(base_dir))

    def preview(self, base_dir: Path) -> DataPreview:
        return preview_dataset(self._root(base_dir))


@hookimpl
def fw_register(registry):
    registry.add("dataset", "episodes", EpisodesSource, config=EpisodesConfig, tags={"modality": "any"})
