"""A source for `fw monitor`: gripper readings as they arrive, here from a CSV file that a logger appends to.

Swap the reading loop for your robot's middleware (a ROS 2 subscription, a socket): a source only has to give
``Message``s in time order and, where it can, stop the robot at a detection.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl
from fw.framework.messages import LiveEpisode, Message


class GripperCsvConfig(Config):
    path: str = Field(description="a CSV with the columns t, opening, force (t in s from the task's start)")
    follow: bool = Field(False, description="keep reading while the file grows (a live logger), until --seconds")
    seconds: float = Field(30.0, gt=0, description="how long the task runs at most")


class GripperCsv:
    """Gripper readings (opening, force) from a CSV file, row by row."""

    def __init__(self, config: GripperCsvConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        """What the conformance suite builds it with: the small file beside this one (offline, fast)."""
        return {"path": str(Path(__file__).with_name("gripper_example.csv"))}

    def open(self, hints: dict[str, Any]) -> LiveEpisode:
        stopped: dict[str, float] = {}

        def messages():
            start, seen = time.monotonic(), 0
            while True:
                with open(self.config.path, newline="") as f:
                    rows = list(csv.DictReader(f))[seen:]
                for row in rows:
                    t = float(row["t"])
                    if t > self.config.seconds or stopped:
                        return
                    yield Message(
                        t,
                        "gripper",
                        np.array([float(row["opening"]), float(row["force"])]),
                        columns=["opening", "force"],
                    )
                seen += len(rows)
                if not self.config.follow or time.monotonic() - start > self.config.seconds:
                    return
                time.sleep(0.02)

        def halt(t: float) -> dict[str, Any]:
            stopped["at"] = t  # here: publish your robot's stop, and say when it took effect
            return {"halted_at": t}

        return LiveEpisode(Path(self.config.path).stem, messages(), halt=halt, meta={"source": "gripper-csv"})


@hookimpl
def fw_register(registry):
    registry.add("source", "my-gripper-csv", GripperCsv, config=GripperCsvConfig)
