"""Tiny LeRobot v2.1 and StarVLA-layout datasets written by hand (pyarrow + PyAV), not by the
harness writer, so reader tests do not just check the writer against itself."""

import json
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def _mp4(path: Path, frames: np.ndarray, fps: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264rgb", rate=fps)
        s.width, s.height, s.pix_fmt, s.options = frames.shape[2], frames.shape[1], "rgb24", {"crf": "0"}
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def _list_col(x):
    # HF datasets' Sequence feature: a variable-size list column (not fixed-size)
    return pa.array([list(map(float, r)) for r in x], pa.list_(pa.float32()))


def make_episodes(lengths=(6, 9), state_dim=8, action_dim=7, size=32, seed=0):
    rng = np.random.default_rng(seed)
    return [
        {
            "state": rng.normal(size=(n, state_dim)).astype(np.float32),
            "action": rng.uniform(-1, 1, size=(n, action_dim)).astype(np.float32),
            "cams": {c: rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8) for c in ("image", "wrist_image")},
            "task": f"put the bowl number {i} on the plate",
        }
        for i, n in enumerate(lengths)
    ]


def write_v2(root: Path, episodes, version="v2.1", starvla=False, fps=10) -> Path:
    """LeRobot v2.x: per-episode parquet + per-episode mp4; StarVLA adds meta/modality.json
    and (GR1-style) an annotation column holding the task index."""
    root = Path(root)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    S, A = episodes[0]["state"].shape[1], episodes[0]["action"].shape[1]
    size = episodes[0]["cams"]["image"].shape[1]
    features = {f"observation.images.{c}": {"dtype": "video", "shape": [size, size, 3],
                                             "names": ["height", "width", "channel"]} for c in ("image", "wrist_image")}
    features.update({
        "observation.state": {"dtype": "float32", "shape": [S], "names": None},
        "action": {"dtype": "float32", "shape": [A], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1]}, "frame_index": {"dtype": "int64", "shape": [1]},
        "episode_index": {"dtype": "int64", "shape": [1]}, "index": {"dtype": "int64", "shape": [1]},
        "task_index": {"dtype": "int64", "shape": [1]},
    })
    if starvla:
        features["annotation.human.action.task_description"] = {"dtype": "int64", "shape": [1]}
    info = {"codebase_version": version, "robot_type": "franka", "fps": fps, "chunks_size": 1000,
            "total_episodes": len(episodes), "total_frames": sum(len(e["action"]) for e in episodes),
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "features": features}
    (root / "meta/info.json").write_text(json.dumps(info))
    tasks = {e["task"]: i for i, e in enumerate(episodes)}
    # StarVLA/GR00T: task index 0 is often a validity label; shift real tasks by one to catch
    # a reader that confuses task_index with the annotation column
    offset = 1 if starvla else 0
    lines = [{"task_index": i + offset, "task": t} for t, i in tasks.items()]
    if starvla:
        lines.insert(0, {"task_index": 0, "task": "valid"})
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (root / "meta/episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": i, "tasks": [e["task"]], "length": len(e["action"])}) + "\n"
        for i, e in enumerate(episodes)))
    total = 0
    for i, e in enumerate(episodes):
        n = len(e["action"])
        cols = {
            "observation.state": _list_col(e["state"]), "action": _list_col(e["action"]),
            "timestamp": pa.array(np.arange(n, dtype=np.float32) / fps),
            "frame_index": pa.array(np.arange(n)), "episode_index": pa.array(np.full(n, i)),
            "index": pa.array(np.arange(total, total + n)),
            "task_index": pa.array(np.full(n, 0 if starvla else tasks[e["task"]])),
        }
        if starvla:
            cols["annotation.human.action.task_description"] = pa.array(np.full(n, tasks[e["task"]] + offset))
        path = root / f"data/chunk-000/episode_{i:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)
        for c, frames in e["cams"].items():
            _mp4(root / f"videos/chunk-000/observation.images.{c}/episode_{i:06d}.mp4", frames, fps)
        total += n
    if starvla:
        modality = {
            "state": {"eef": {"start": 0, "end": 6}, "gripper": {"start": 6, "end": S}},
            "action": {"delta": {"start": 0, "end": 6}, "gripper": {"start": 6, "end": A}},
            "video": {"primary_image": {"original_key": "observation.images.image"},
                      "wrist_image": {"original_key": "observation.images.wrist_image"}},
            "annotation": {"human.action.task_description": {
                "original_key": "annotation.human.action.task_description"}},
        }
        (root / "meta/modality.json").write_text(json.dumps(modality))
    return root


# GR00T's GR1 humanoid layout: 44-D state and action in these parts (meta/modality.json)
GR1_PARTS = (("left_arm", 7), ("left_hand", 6), ("left_leg", 6), ("neck", 3), ("right_arm", 7), ("right_hand", 6),
             ("right_leg", 6), ("waist", 3))


def write_gr1(root: Path, lengths=(6, 9), seed=0) -> Path:
    """A GR00T-layout GR1 dataset: 44-D state/action described part by part, one ego camera."""
    eps = make_episodes(lengths, state_dim=44, action_dim=44, seed=seed)
    for e in eps:
        e["state"] = (e["state"] * 2.0).astype(np.float32)  # joint angles beyond +-pi/2, as a GR1 has
    write_v2(root, eps, starvla=True)
    layout, i = {}, 0
    for name, n in GR1_PARTS:
        layout[name] = {"start": i, "end": i + n}
        i += n
    modality = json.loads((Path(root) / "meta/modality.json").read_text())
    modality.update({"state": layout, "action": layout,
                     "video": {"ego_view": {"original_key": "observation.images.image"}}})
    (Path(root) / "meta/modality.json").write_text(json.dumps(modality))
    return Path(root)
