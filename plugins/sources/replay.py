"""`replay`: a recorded episode (a folder of any fw data set) given as sensor messages in time order.

Frames, gripper rows and symbol records arrive one message each at their timestamps, audio in chunks of
``audio_chunk_s``. The pace is `fw monitor`'s ``--speed`` (recorded pace by default)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field

from fw.framework.dataformat import EPISODE_FILE, MANIFEST, read_episode, read_manifest
from fw.framework.errors import DataError
from fw.framework.contract import Config, hookimpl
from fw.framework.messages import LiveEpisode, episode_messages


class ReplayConfig(Config):
    path: str = Field(description="an episode folder (with episode.json), or a data set folder with --episode")
    episode: str | None = Field(None, description="the episode id, when path is a data set")
    audio_chunk_s: float = Field(0.05, gt=0, le=1.0, description="audio arrives in chunks of this length (s)")


class Replay:
    """A recorded episode replayed as timestamped sensor messages (frames, audio chunks, gripper, symbols)."""

    def __init__(self, config: ReplayConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"path": "{example}"}  # the conformance suite's example data set (its first episode)

    def folder(self) -> Path:
        path = Path(self.config.path).expanduser()
        if (path / EPISODE_FILE).is_file():
            return path
        if (path / MANIFEST).is_file():
            ids = [e["id"] for e in read_manifest(path)["episodes"]]
            wanted = self.config.episode or (ids[0] if ids else None)
            if wanted not in ids:
                raise DataError(
                    f"{path} has no episode '{wanted}'; it has {', '.join(ids[:8])}{' ...' if len(ids) > 8 else ''}"
                )
            return path / "episodes" / wanted
        raise DataError(f"{path} is neither an episode folder (episode.json) nor a data set (dataset.json)")

    def open(self, hints: dict[str, Any]) -> LiveEpisode:
        episode = read_episode(self.folder())
        modalities = hints.get("modalities")
        missing = [m for m in modalities or [] if m not in {s.modality for s in episode.streams.values()}]
        if missing:
            raise DataError(f"episode '{episode.id}' has no {', '.join(missing)} stream, which the model reads")
        empty = [
            s.modality
            for s in episode.streams.values()
            if (modalities is None or s.modality in modalities) and len(s.times) == 0
        ]
        if empty:  # as fw data check says it of the folder
            raise DataError(f"episode '{episode.id}': stream '{empty[0]}' is empty (no messages to replay)")
        return LiveEpisode(
            episode.id,
            episode_messages(episode, modalities, self.config.audio_chunk_s),
            label=episode.label,
            onset=episode.onset,
            meta={"source": "replay"},
        )


@hookimpl
def fw_register(registry):
    registry.add("source", "replay", Replay, config=ReplayConfig)
