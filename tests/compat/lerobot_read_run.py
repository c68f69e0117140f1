"""Run inside a virtual environment holding LeRobot's dataset package (lerobot-dataset), not the
harness: LeRobot's own LeRobotDataset opens a harness-written dataset offline. Prints one JSON
line: episodes, frames, fps, tasks, and per sampled frame its task string and the image's bytes
digest, for the harness to compare against its own reader."""

import hashlib
import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")
try:
    from ledataset.datasets.lerobot_dataset import LeRobotDataset
except ImportError:  # the full lerobot package names it this way
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, picks = sys.argv[1], [int(i) for i in sys.argv[2].split(",")]
ds = LeRobotDataset("local/harness-written", root=root, video_backend=os.environ.get("VIDEO_BACKEND", "pyav"))
rows = []
for i in picks:
    item = ds[i]
    cams = sorted(k for k in item if k.startswith("observation.images."))
    digests = {}
    for k in cams:
        img = (item[k].permute(1, 2, 0).numpy() * 255.0).round().clip(0, 255).astype("uint8")
        digests[k] = hashlib.sha256(img.tobytes()).hexdigest()[:16]
    rows.append({"index": i, "task": item["task"], "episode": int(item["episode_index"]),
                 "frame": int(item["frame_index"]), "state": item["observation.state"].tolist(), "images": digests})
print(json.dumps({"episodes": ds.num_episodes, "frames": ds.num_frames, "fps": ds.fps,
                  "tasks": list(ds.meta.tasks.index), "rows": rows}))
