"""Writes tests/data/lerobot-v3-tiny with LeRobot's own writer (run once, in a venv with `lerobot`; fw's
venv cannot hold it: lerobot 0.4.4 pins torch < 2.11):

    python3 -m venv /work/lerobot-venv && /work/lerobot-venv/bin/python -m pip install lerobot==0.4.4
    /work/lerobot-venv/bin/python tests/data/make_lerobot_fixture.py

and lerobot-v3-images (frames as PNG in the parquet rows, no video). It also writes lerobot-v3-tiny.expected.json: what LeRobot's loader reads back from the set (per episode:
its task, the state rows and the mean colour of the first frame), for the test that fw reads the same.
"""

import json
import shutil
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

HERE = Path(__file__).resolve().parent
ROOT = HERE / "lerobot-v3-tiny"
FEATURES = {
    "observation.images.top": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (2,), "names": ["width", "force"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["width", "force"]},
}

shutil.rmtree(ROOT, ignore_errors=True)
ds = LeRobotDataset.create(
    "fw/lerobot-v3-tiny", fps=10, root=ROOT, features=FEATURES, use_videos=True, robot_type="tiny"
)
for ep, task in enumerate(["safe", "DIS"]):
    for i in range(6):
        colour = np.array([40 * i, 200 - 30 * i, 100 + 60 * ep], dtype=np.uint8)
        ds.add_frame(
            {
                "observation.images.top": np.broadcast_to(colour, (32, 32, 3)).copy(),
                "observation.state": np.array([0.1 * i, ep + 0.01 * i], dtype=np.float32),
                "action": np.array([0.1 * i + 0.05, 0.0], dtype=np.float32),
                "task": task,
            }
        )
    ds.save_episode()
ds.finalize()

# the same without videos: frames as PNG in the parquet rows (``image`` features)
IMAGES = HERE / "lerobot-v3-images"
shutil.rmtree(IMAGES, ignore_errors=True)
still = LeRobotDataset.create(
    "fw/lerobot-v3-images",
    fps=5,
    root=IMAGES,
    use_videos=False,
    features={
        **FEATURES,
        "observation.images.top": {**FEATURES["observation.images.top"], "dtype": "image", "shape": (8, 8, 3)},
    },
)
for i in range(3):
    still.add_frame(
        {
            "observation.images.top": np.full((8, 8, 3), 50 * i, np.uint8),
            "observation.state": np.array([i, -i], dtype=np.float32),
            "action": np.zeros(2, dtype=np.float32),
            "task": "look",
        }
    )
still.save_episode()
still.finalize()

back = LeRobotDataset("fw/lerobot-v3-tiny", root=ROOT, video_backend="pyav")
expected = []
for ep in range(back.num_episodes):
    start, end = back.meta.episodes[ep]["dataset_from_index"], back.meta.episodes[ep]["dataset_to_index"]
    items = [back[i] for i in range(start, end)]
    expected.append(
        {
            "task": items[0]["task"],
            "state": [it["observation.state"].tolist() for it in items],
            "first_frame_mean": (items[0]["observation.images.top"].mean(dim=(1, 2)) * 255).tolist(),
        }
    )
(HERE / "lerobot-v3-tiny.expected.json").write_text(json.dumps({"episodes": expected}, indent=1))
print(
    f"{ROOT}: {back.num_episodes} episodes, {back.num_frames} frames;",
    sum(p.stat().st_size for p in ROOT.rglob("*") if p.is_file()),
    "bytes",
)
