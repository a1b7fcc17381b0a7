"""Classical frame encoders: no network, no weights (the CNN encoders live in their own module)."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.steppers import StatelessRowwise


class FramePixelsConfig(Config):
    size: int = Field(16, ge=2, le=256, description="frames are resized to size x size")
    grayscale: bool = Field(False, description="one channel instead of three")


class FramePixels(StatelessRowwise):
    """Each frame resized to a small thumbnail and flattened to [0, 1] pixels (the input of IPCA baselines)."""

    def __init__(self, config: FramePixelsConfig):
        self.config = config

    def transform(self, stream: Any) -> Features:
        from PIL import Image

        size, gray = self.config.size, self.config.grayscale
        rows = []
        for frame in stream.data:
            img = Image.fromarray(np.asarray(frame, dtype=np.uint8)).convert("L" if gray else "RGB")
            rows.append(np.asarray(img.resize((size, size), Image.BILINEAR), dtype=np.float32).reshape(-1) / 255.0)
        return Features(np.stack(rows), np.asarray(stream.times, dtype=np.float64), "sequence")


@hookimpl
def fw_register(registry):
    registry.add(
        "encoder",
        "frame-pixels",
        FramePixels,
        config=FramePixelsConfig,
        tags={"modality": ("frames",), "output": "sequence", "trainer": "fit", "frozen": True},
    )
