"""Writes tests/data/broken-dataset: one good episode and one episode per kind of damage.

Run once (python tests/data/make_broken_dataset.py); the folder is committed, and
test_episodes.py asserts the reason `fw data check` gives for each episode. EXPECTED maps
each episode to a phrase of its reason.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

EXPECTED = {
    "good": None,
    "missing-stream": "missing stream 'gripper'",
    "unreadable-image": "unreadable image",
    "unreadable-wav": "unreadable WAV",
    "times-not-increasing": "timestamps are not increasing",
    "nan-values": "NaN values",
    "unknown-label": "unknown label 'EXPLODED'",
    "checksum-mismatch": "checksum mismatch in gripper.csv",
}


def main() -> None:
    from conftest import make_episode  # the same small episodes the tests write
    from fw.framework.datawriter import DatasetWriter

    out = HERE / "broken-dataset"
    shutil.rmtree(out, ignore_errors=True)
    rng = np.random.default_rng(0)
    with DatasetWriter(out, "broken", ["safe", "LOC"], "safe") as w:
        for i, name in enumerate(EXPECTED):
            ep = make_episode(i, "LOC" if i % 2 else "safe", 1.0, rng)
            ep.id = name
            if name == "times-not-increasing":
                ep.streams["gripper"].times[5] = ep.streams["gripper"].times[4]
            if name == "nan-values":
                ep.streams["gripper"].data[3, 1] = np.nan
            w.add(ep)
    eps = out / "episodes"
    # damage after writing, as a disk, a crash or a careless edit would
    doc = json.loads((eps / "missing-stream" / "episode.json").read_text())
    del doc["streams"]["gripper"]
    (eps / "missing-stream" / "episode.json").write_text(json.dumps(doc))
    (eps / "missing-stream" / "gripper.csv").unlink()
    (eps / "unreadable-image" / "frames" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    (eps / "unreadable-wav" / "audio.wav").write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunk")
    doc = json.loads((eps / "unknown-label" / "episode.json").read_text())
    doc["label"] = "EXPLODED"
    (eps / "unknown-label" / "episode.json").write_text(json.dumps(doc))
    with open(eps / "checksum-mismatch" / "gripper.csv", "a") as f:
        f.write("9.9,0.0,0.0\n")
    # the checks that compare against the manifest's checksums would catch every edit above first;
    # refresh those files' checksums so that each episode shows its own, deeper damage
    manifest = json.loads((out / "dataset.json").read_text())
    from fw.framework.dataformat import _sha256

    for entry in manifest["episodes"]:
        if entry["id"] == "checksum-mismatch":
            continue
        folder = eps / entry["id"]
        entry["files"] = {
            p.relative_to(folder).as_posix(): _sha256(p) for p in sorted(folder.rglob("*")) if p.is_file()
        }
    manifest["created"] = "2026-12-13T00:00:00Z"
    (out / "dataset.json").write_text(json.dumps(manifest, indent=1))


if __name__ == "__main__":
    main()
