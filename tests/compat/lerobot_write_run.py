"""Run inside a virtual environment holding LeRobot's dataset package: LeRobot's own writer
(LeRobotDataset.create / add_frame / save_episode / finalize) writes a small two-camera dataset
with AV1 videos, for the harness's reader to open. Prints one JSON line: what was written."""

import json
import os
import sys

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
try:
    from ledataset.datasets.lerobot_dataset import LeRobotDataset
except ImportError:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

root = sys.argv[1]
size, lengths, tasks = 32, (5, 7), ("put the bowl on the plate", "open the drawer")
features = {
    "observation.images.image": {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channel"]},
    "observation.images.wrist_image": {"dtype": "video", "shape": (size, size, 3),
                                       "names": ["height", "width", "channel"]},
    "observation.state": {"dtype": "float32", "shape": (8,), "names": [f"s{i}" for i in range(8)]},
    "action": {"dtype": "float32", "shape": (7,), "names": [f"a{i}" for i in range(7)]},
}
ds = LeRobotDataset.create("local/lerobot-written", fps=10, features=features, root=root, robot_type="franka",
                           use_videos=True)
rng = np.random.default_rng(0)
states = []
for e, n in enumerate(lengths):
    for _ in range(n):
        state = rng.normal(size=8).astype(np.float32)
        states.append(state.tolist())
        ds.add_frame({"observation.images.image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                      "observation.images.wrist_image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                      "observation.state": state, "action": rng.uniform(-1, 1, 7).astype(np.float32),
                      "task": tasks[e]})
    ds.save_episode()
ds.finalize()
print(json.dumps({"lengths": list(lengths), "tasks": list(tasks), "states": states}))
