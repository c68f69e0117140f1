"""Run inside the full LeRobot environment (`lerobot` 0.4.4, not the harness).

    python lerobot_tools_run.py read DATASET      LeRobot's LeRobotDataset over a local dataset
    python lerobot_tools_run.py stats NPZ JSON    LeRobot's own statistics of the arrays in NPZ
Prints one JSON line."""

import json
import sys

import numpy as np


def read(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/edited", root=root)
    item = ds[len(ds) - 1]
    stats = ds.meta.stats
    return {"episodes": ds.meta.total_episodes, "frames": len(ds), "last_episode": int(item["episode_index"]),
            "image_shape": list(item["observation.images.agentview"].shape),
            "camera_std_shape": list(np.asarray(stats["observation.images.agentview"]["std"]).shape)}


def stats(npz, out):
    from lerobot.datasets.compute_stats import auto_downsample_height_width, get_feature_stats, sample_indices

    d = np.load(npz)
    result = {}
    for key in d.files:
        x = d[key]
        if x.ndim == 4:  # frames (T, H, W, 3): sampled and downsampled as LeRobot's writer does
            picked = np.stack([auto_downsample_height_width(f.transpose(2, 0, 1)) for f in x[sample_indices(len(x))]])
            s = get_feature_stats(picked, axis=(0, 2, 3), keepdims=True)
            s = {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in s.items()}
        else:
            s = get_feature_stats(x, axis=0, keepdims=x.ndim == 1)
        result[key] = {k: np.asarray(v, dtype=np.float64).tolist() for k, v in s.items()}
    with open(out, "w") as f:
        json.dump(result, f)
    return {"features": sorted(result)}


if __name__ == "__main__":
    print(json.dumps(read(sys.argv[2]) if sys.argv[1] == "read" else stats(sys.argv[2], sys.argv[3])))
