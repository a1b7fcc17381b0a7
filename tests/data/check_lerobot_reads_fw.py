"""LeRobot's own loader on a set fw exported (run in a venv with `lerobot`, not fw's: lerobot 0.4.4 pins torch < 2.11):

    fw data export lerobot SIMULATED_SET --out /tmp/sim-lerobot
    /work/lerobot-venv/bin/python tests/data/check_lerobot_reads_fw.py /tmp/sim-lerobot SIMULATED_SET

Reads every frame with both video backends, and compares frame 5 of the first episode with fw's PNG.
"""

import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from PIL import Image

root, fw_set = sys.argv[1], Path(sys.argv[2])
for backend in ("pyav", "torchcodec"):
    ds = LeRobotDataset(
        "fw/export", root=root, video_backend=backend, delta_timestamps={"observation.images.camera": [-0.1, 0.0]}
    )
    items = [ds[i] for i in range(len(ds))]
    print(
        f"{backend}: {ds.num_episodes} episodes, {ds.num_frames} frames at {ds.fps} fps read; features "
        f"{', '.join(sorted(ds.features))}"
    )
print(
    "item 5:",
    {
        k: (tuple(v.shape) if hasattr(v, "shape") and v.ndim else (v.item() if hasattr(v, "item") else v))
        for k, v in items[5].items()
    },
)
first = sorted((fw_set / "episodes").iterdir())[0]
ref = np.asarray(Image.open(first / "frames" / "000005.png").convert("RGB"), float)
img = items[5]["observation.images.camera"][1].permute(1, 2, 0).numpy() * 255
print(
    f"frame 5 of {first.name} as LeRobot decodes it vs fw's PNG: mean |difference| {np.abs(img - ref).mean():.2f} "
    "of 255 (H.264 at crf 18)"
)
print("episode labels in LeRobot's episodes table:", [ds.meta.episodes[i]["fw/label"] for i in range(ds.num_episodes)])
