"""The on-disk cache of frozen features, and the one cache root of fw.

A fit encoder tagged ``frozen: True`` computes features that do not depend on the train
split (a pretrained CNN, MFCC, pooled statistics). Its output for an episode is computed
once per (data set fingerprint, episode, stream, the chain of encoder names and configs up
to it, and whatever ``cache_token()`` the encoder adds, e.g. a digest of its weights), and
stored under ``FW_CACHE_DIR`` (default: the per-user cache folder). Writes are atomic — a
temporary file renamed into place — so an interrupted run never leaves a poisoned entry.
Every later seed, trial and study reuses them.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from .contract import Features, optional


def cache_root() -> Path:
    env = os.environ.get("FW_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("fw"))


def chain_token(name: str, config: BaseModel, encoder: Any) -> str:
    """What identifies one encoder's computation: its name, config and (optionally) weights."""
    return json.dumps([name, config.model_dump(mode="json"), optional(encoder, "cache_token")()], sort_keys=True)


class FeatureCache:
    def __init__(self, root: Path | None = None):
        self.root = (root or cache_root()) / "features"
        self.hits = self.misses = 0

    def key(self, fingerprint: str, episode: str, stream: str, chain: list[str]) -> str:
        return hashlib.sha256(json.dumps([fingerprint, episode, stream, chain]).encode()).hexdigest()

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.npz"

    def get(self, key: str) -> Features | None:
        path = self._path(key)
        try:
            with np.load(path, allow_pickle=False) as z:
                times = z["times"] if z["has_times"] else None
                values, kind = z["values"], str(z["kind"])
            if (
                kind not in ("sequence", "vector")
                or not np.issubdtype(values.dtype, np.number)
                or (times is not None and len(times) != len(values))
            ):
                raise ValueError("not a feature entry")
            feats = Features(values, times, "sequence" if kind == "sequence" else "vector")
        except FileNotFoundError:
            self.misses += 1
            return None
        except Exception:  # a damaged entry (cut short, overwritten, not ours) is a miss, and is written anew
            Path(path).unlink(missing_ok=True)
            self.misses += 1
            return None
        self.hits += 1
        return feats

    def put(self, key: str, feats: Features) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(
                    f,
                    values=feats.values,
                    times=feats.times if feats.times is not None else np.zeros(0),
                    has_times=feats.times is not None,
                    kind=feats.kind,
                )
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
