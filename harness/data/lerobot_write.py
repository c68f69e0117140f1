"""Write episodes as a LeRobot v3.0 dataset.

Layout (what `lerobot` 0.4 reads):
    meta/info.json                     version, fps, features, path templates, totals
    meta/tasks.parquet                 task (instruction text) <-> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, where its
                                       rows and video segments live (from/to timestamps), and its
                                       stats/<feature>/<stat> columns (LeRobot's tools read them)
    meta/stats.json                    stats of every feature, cameras included (harness.data.lerobot_stats)
    data/chunk-000/file-000.parquet    frames of many episodes, rotated by size
    videos/<key>/chunk-000/file-000.mp4  that camera's frames of many episodes, concatenated
Cameras go to mp4 (`storage="video"`) or as PNG bytes inside the parquet (`storage="image"`).
The writer streams: it holds one episode at a time.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from harness.data import lerobot_stats
from harness.data.episode import Episode
from harness.data.lerobot_read import ENV_STATE_KEY
from harness.data.stats import compute_stats
from harness.data.video import CODECS, VideoWriter
from harness.io import atomic_write_json as write_json

CHUNKS_SIZE = 1000  # files per chunk folder, as LeRobot
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
IMAGE_KEY = "observation.images.{}"
ENV_STATE_NAMES = ("object_x", "object_y", "object_z")  # the moved object's world position


def _png(frame: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _vector(x: np.ndarray) -> pa.Array:
    x = np.asarray(x, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1])


class _Rotating:
    """Chunk/file index of the current output file; advance when it has grown past the limit."""

    def __init__(self, limit_mb: float):
        self.limit, self.chunk, self.file = limit_mb * 1e6, 0, 0

    def advance(self) -> None:
        self.file += 1
        if self.file == CHUNKS_SIZE:
            self.chunk, self.file = self.chunk + 1, 0


def write_tasks(path: Path, tasks: dict[str, int]) -> None:
    """meta/tasks.parquet as LeRobot writes it: a pandas frame of task_index indexed by the task text
    (LeRobot looks tasks up by that index: `tasks.loc[text]`, `tasks.iloc[i].name`)."""
    import pandas as pd

    frame = pd.DataFrame({"task_index": pd.array(list(tasks.values()), dtype="int64")}, index=list(tasks))
    frame.to_parquet(path)


def dataset_stats(ep_stats: list[dict], state: np.ndarray | None, action: np.ndarray | None) -> dict:
    """meta/stats.json: every feature combined from its episodes as LeRobot combines them; state and
    action keep the exact statistics the harness normalises with (mean/std/min/max/q01/q99 over
    all frames) beside the histogram quantiles q10/q50/q90."""
    out = lerobot_stats.to_json(lerobot_stats.aggregate(ep_stats))
    for key, values in (("observation.state", state), ("action", action)):
        if values is not None and key in out:
            out[key].update(compute_stats(values))
    return out


def write_lerobot_v3(root: str | Path, episodes: Iterable[Episode], fps: int, robot_type: str = "panda",
                     state_names: tuple[str, ...] | None = None, action_names: tuple[str, ...] | None = None,
                     storage: str = "video", codec: str = "libx264rgb", data_file_mb: float = 100.0,
                     video_file_mb: float = 500.0) -> dict:
    """Write `episodes` (in order; episode_index = position) under `root`; returns info.json.

    `root` should be a fresh folder: callers write to a temporary one and rename it.
    """
    if storage not in ("video", "image"):
        raise ValueError(f"storage must be 'video' or 'image', got {storage!r}")
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {sorted(CODECS)}, got {codec!r}")
    root = Path(root)
    tasks: dict[str, int] = {}
    ep_rows: list[dict] = []
    states, actions, ep_stats = [], [], []
    data_pos, video_pos = _Rotating(data_file_mb), _Rotating(video_file_mb)
    data_writer: pq.ParquetWriter | None = None
    videos: dict[str, VideoWriter] = {}
    cams: list[str] = []
    shapes: dict[str, tuple[int, ...]] = {}
    total = 0
    with_env = False  # the first episode decides: every episode records object positions, or none
    for ep_index, ep in enumerate(episodes):
        if not cams:
            cams = list(ep.images)
            shapes = {c: ep.images[c].shape[1:] for c in cams}
        T = len(ep)
        task_index = tasks.setdefault(ep.instruction, len(tasks))
        row: dict = {"episode_index": ep_index, "tasks": [ep.instruction], "length": T,
                     "data/chunk_index": data_pos.chunk, "data/file_index": data_pos.file,
                     "dataset_from_index": total, "dataset_to_index": total + T}
        columns = {
            "observation.state": _vector(ep.state),
            "action": _vector(ep.action),
            "timestamp": pa.array(np.arange(T, dtype=np.float32) / fps),
            "frame_index": pa.array(np.arange(T, dtype=np.int64)),
            "episode_index": pa.array(np.full(T, ep_index, dtype=np.int64)),
            "index": pa.array(np.arange(total, total + T, dtype=np.int64)),
            "task_index": pa.array(np.full(T, task_index, dtype=np.int64)),
        }
        if ep_index == 0:
            with_env = ep.env_state is not None
        if (ep.env_state is not None) != with_env:
            raise ValueError(f"episode {ep_index} {'lacks' if with_env else 'has'} the object positions the first "
                             "episode has (or lacks): a dataset's episodes share their features")
        if with_env:
            columns[ENV_STATE_KEY] = _vector(ep.env_state)
        for cam in cams:
            key = IMAGE_KEY.format(cam)
            frames = ep.images[cam]
            if storage == "image":
                columns[key] = pa.array([{"bytes": _png(f), "path": None} for f in frames],
                                        type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
                continue
            vw = videos.get(cam)
            if vw is None:
                path = root / VIDEO_PATH.format(video_key=key, chunk_index=video_pos.chunk, file_index=video_pos.file)
                vw = videos[cam] = VideoWriter(path, fps, frames.shape[1], frames.shape[2], codec)
            row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"] = video_pos.chunk, video_pos.file
            row[f"videos/{key}/from_timestamp"] = vw.frames / fps
            vw.write(frames)
            row[f"videos/{key}/to_timestamp"] = vw.frames / fps
        table = pa.table(columns)
        if data_writer is None:
            path = root / DATA_PATH.format(chunk_index=data_pos.chunk, file_index=data_pos.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            data_writer = pq.ParquetWriter(path, table.schema)
        data_writer.write_table(table)
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        stats = lerobot_stats.episode_stats(
            {"observation.state": ep.state, "action": ep.action,
             **({ENV_STATE_KEY: ep.env_state} if with_env else {}),
             **{k: columns[k].to_numpy() for k in lerobot_stats.SCALAR_FEATURES}},
            {IMAGE_KEY.format(cam): ep.images[cam] for cam in cams})
        row.update(lerobot_stats.episode_columns(stats))
        ep_stats.append(stats)
        ep_rows.append(row)
        states.append(ep.state)
        actions.append(ep.action)
        total += T
        # rotate files between episodes, never inside one
        if data_writer is not None and Path(data_writer.where).stat().st_size > data_pos.limit:
            data_writer.close()
            data_writer = None
            data_pos.advance()
        if videos and storage == "video":
            first = next(iter(videos.values()))
            if first.bytes > video_pos.limit:
                for vw in videos.values():
                    vw.close()
                videos = {}
                video_pos.advance()
    if not ep_rows:
        raise ValueError("no episodes to write")
    if data_writer is not None:
        data_writer.close()
    for vw in videos.values():
        vw.close()

    state, action = np.concatenate(states), np.concatenate(actions)
    S, A = state.shape[1], action.shape[1]
    features: dict = {}
    for cam in cams:
        h, w, c = shapes[cam]
        feat = {"dtype": storage, "shape": [h, w, c], "names": ["height", "width", "channels"]}
        if storage == "video":
            name, pix_fmt, _ = CODECS[codec]
            feat["info"] = {"video.height": h, "video.width": w, "video.codec": "h264", "video.encoder": name,
                            "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": fps,
                            "video.channels": c, "has_audio": False}
        features[IMAGE_KEY.format(cam)] = feat
    features["observation.state"] = {"dtype": "float32", "shape": [S], "names": list(state_names or range(S))}
    features["action"] = {"dtype": "float32", "shape": [A], "names": list(action_names or range(A))}
    if with_env:
        features[ENV_STATE_KEY] = {"dtype": "float32", "shape": [len(ENV_STATE_NAMES)], "names": list(ENV_STATE_NAMES)}
    for key, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                       ("index", "int64"), ("task_index", "int64")):
        features[key] = {"dtype": dtype, "shape": [1], "names": None}
    for k in ("observation.state", "action"):
        names = features[k]["names"]
        features[k]["names"] = [str(n) for n in names]

    meta = root / "meta"
    (meta / "episodes/chunk-000").mkdir(parents=True, exist_ok=True)
    write_tasks(meta / "tasks.parquet", tasks)
    pq.write_table(pa.Table.from_pylist(ep_rows), meta / "episodes/chunk-000/file-000.parquet")
    write_json(meta / "stats.json", dataset_stats(ep_stats, state, action))
    info = {
        "codebase_version": "v3.0",
        "robot_type": robot_type,
        "total_episodes": len(ep_rows),
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": data_file_mb,
        "video_files_size_in_mb": video_file_mb,
        "fps": fps,
        "splits": {"train": f"0:{len(ep_rows)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if storage == "video" else None,
        "features": features,
    }
    write_json(meta / "info.json", info)  # last: its presence marks a complete dataset
    record_data_digests(root)
    return info


def record_data_digests(root: str | Path, source: str = "thaw") -> Path:
    """digests.json for the frame and video files (meta/ is covered by the dataset fingerprint,
    which includes this manifest): a reader refuses a data file that changed after writing."""
    from harness import integrity

    return integrity.record_tree(root, source, skip=("meta/",))
