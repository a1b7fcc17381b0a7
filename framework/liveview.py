"""The optional live view of ``fw monitor --rerun``: the episode as rerun (https://rerun.io) shows it.

Camera frames as they arrive, every tick's class probabilities as one line per class, the threshold, and the
detection (and the estimated onset) as log lines, all on the episode's clock (timeline ``episode``). Target
``spawn``: a rerun viewer is started and fed as the episode runs (a machine with a display); any other target is
a recording file (``.rrd``) written as it goes, opened later with ``rerun FILE.rrd``.

rerun-sdk is an optional dependency (``pip install -e '.[rerun]'``; its wheel, the viewer included, is about
190 MB): fw does not import it unless asked.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .episodes import kind_of
from .errors import FwError


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise FwError(
            "fw monitor --rerun needs the package rerun-sdk: pip install -e '.[rerun]' "
            "(about 190 MB with its viewer), or leave --rerun out"
        ) from None
    return rerun


class RerunView:
    """Logs a monitored episode to a rerun recording (a file, or a spawned viewer)."""

    def __init__(self, target: str, episode: str, classes: list[str], threshold: float):
        rr = self.rr = _rerun()
        self.classes = classes
        self.rec = rr.RecordingStream("fw-monitor", recording_id=episode)
        if target == "spawn":
            if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise FwError(
                    "fw monitor --rerun spawn: this machine has no display for the viewer; write a "
                    "recording instead (--rerun watch.rrd) and open it with `rerun watch.rrd` elsewhere"
                )
            self.rec.spawn()
            self.path: Path | None = None
        else:
            self.path = Path(target).expanduser()
            if self.path.suffix != ".rrd":
                raise FwError(f"fw monitor --rerun {target}: give a recording file ending in .rrd, or 'spawn'")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(self.path))
        self.rec.log("probability/threshold", rr.SeriesLines(colors=[128, 128, 128], names="threshold"), static=True)
        self.threshold = threshold
        self.detected = False

    def message(self, msg: Any) -> None:
        """Camera frames as they arrive, each camera its own image (``camera``; a further camera ``frames.NAME`` as
        ``camera_NAME``); other messages reach the view through the ticks' probabilities."""
        if kind_of(msg.modality) != "frames":
            return
        frame = np.asarray(msg.data)
        if frame.ndim == 3 and frame.shape[2] in (3, 4):
            self.rec.set_time("episode", duration=float(msg.t))
            entity = "camera" if msg.modality == "frames" else "camera_" + msg.modality.split(".", 1)[1]
            self.rec.log(entity, self.rr.Image(frame[:, :, :3]))

    def tick(self, row: dict[str, Any]) -> None:
        rr = self.rr
        self.rec.set_time("episode", duration=float(row["t"]))
        if row["probs"] is not None:
            for c in self.classes:
                self.rec.log(f"probability/{c}", rr.Scalars(float(row["probs"][c])))
            self.rec.log("probability/threshold", rr.Scalars(self.threshold))
        if row["detected"] and not self.detected:
            self.detected = True
            onset = f"; it started at {row['onset']:.2f} s" if row.get("onset") is not None else ""
            self.rec.log("events", rr.TextLog(f"detected {row['class']} at {row['t']:.2f} s{onset}", level="WARN"))

    def close(self, summary: dict[str, Any]) -> None:
        rr = self.rr
        self.rec.set_time("episode", duration=float(summary.get("detected_at") or 0.0))
        if summary.get("true_onset") is not None:
            self.rec.set_time("episode", duration=float(summary["true_onset"]))
            self.rec.log("events", rr.TextLog(f"true onset ({summary.get('true')})", level="INFO"))
        self.rec.flush()
        if self.path is not None:
            self.rec.disconnect()
