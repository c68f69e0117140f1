"""Read LeRobot datasets: v3.0, v2.1/v2.0, and StarVLA's LIBERO/GR1 layout (v2.x + modality.json).

Everything except camera frames is loaded at open (it is small); frames are decoded per
episode on demand and kept in a small LRU cache. Camera names are the feature key without
the `observation.images.` prefix; StarVLA's `meta/modality.json` adds its own names
(e.g. `wrist_image` -> `observation.images.wrist_image`).
"""

from __future__ import annotations

import hashlib
import io
import json
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from harness import integrity
from harness.data import state_layout
from harness.data.stats import compute_stats
from harness.data.video import read_video
from harness.errors import ThawError

IMAGE_PREFIX = "observation.images."
ENV_STATE_KEY = "observation.environment_state"  # LeRobot's name for privileged simulator state
TASK_ANNOTATION = "annotation.human.action.task_description"  # GR00T/StarVLA GR1 datasets


def _damaged(path, exc) -> ThawError:
    reason = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
    return ThawError(f"dataset file '{path}' cannot be read ({reason}); the dataset is incomplete or damaged: "
                     "copy it again or regenerate it")


def _read_parquet(path, read):
    """`read(file)` on a parquet file opened verified (harness.integrity.open_verified: a file with piece
    digests has only the pieces read checked, so the scalar columns of an image-in-parquet file cost
    their own bytes, not the images'); a missing, truncated, foreign or changed file is one line naming it."""
    with integrity.open_verified(path, what="dataset file") as f:
        try:
            return read(f)
        except integrity.IntegrityError:
            raise
        except (OSError, pa.ArrowException) as exc:
            raise _damaged(path, exc) from None


def _table(path, columns=None) -> pa.Table:
    return _read_parquet(path, lambda f: pq.ParquetFile(f).read(columns=columns))


def _schema(path) -> pa.Schema:
    return _read_parquet(path, lambda f: pq.ParquetFile(f).schema_arrow)


@dataclass
class EpisodeRecord:
    index: int  # episode_index: the sample's trajectory_id
    length: int
    state: np.ndarray  # float32 [T, S]
    action: np.ndarray  # float32 [T, A]
    frame_index: np.ndarray  # int64 [T]: the sample's base_index
    instructions: list[str]  # per frame (usually one value)
    row: dict  # its meta/episodes row (v3) or episodes.jsonl line (v2)
    env_state: np.ndarray | None = None  # float32 [T, E]: observation.environment_state, where recorded


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ThawError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno})") from None


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _vectors(table, key: str) -> np.ndarray:
    """A list/fixed-size-list column as float32 [rows, dim]."""
    col = table.column(key).combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
        values = col.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(col), -1).astype(np.float32)
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float32).reshape(len(col), -1)


def dataset_fingerprint(root: str | Path) -> str:
    """A digest of a LeRobot dataset's meta/ folder (info, episodes, tasks, stats) and of its data
    files' digests (digests.json): which dataset, and which version of it, wherever it is stored.
    Teacher caches record it; training checks it, so a cache notices changed frames too."""
    root = Path(root)
    h = hashlib.sha256()
    for p in sorted((root / "meta").rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode() + p.read_bytes())
    data = integrity.digest_of_manifest(root)
    if data is not None:
        h.update(b"digests.json" + data.encode())
    return h.hexdigest()[:16]


def ensure_digests(root: Path) -> None:
    """A dataset another tool wrote (LeRobot's) carries no digests: record them at its first use,
    and say so, so that a later change to its frames or videos is refused like one of ours.
    A folder that cannot be written (a read-only share) is read unverified, and that is said too."""
    if integrity.read_manifest(root) is not None:
        return
    import sys

    from harness.data.lerobot_write import record_data_digests

    try:
        record_data_digests(root, source="first-use")
    except OSError as exc:
        print(f"thaw: dataset '{root}' carries no digests and they cannot be recorded there ({exc.strerror}); "
              "its files are read unverified", file=sys.stderr)
        return
    count = len(integrity.read_manifest(root)["files"])
    print(f"thaw: dataset '{root}' carries no digests (written by another tool): recorded those of its {count} "
          f"data and video files in {integrity.manifest_path(root)} at first use; later changes to them are refused",
          file=sys.stderr)


class LeRobotDataset:
    """A LeRobot dataset on disk, read with pyarrow and PyAV (no `lerobot` dependency)."""

    def __init__(self, root: str | Path, state_key: str = "observation.state", action_key: str = "action",
                 cache_episodes: int = 64, state_parts=(), action_parts=(), state_sin_cos: bool = False,
                 cache_mb: float = 1024):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ThawError(f"dataset folder '{self.root}' does not exist")
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise ThawError(f"'{self.root}' is not a LeRobot dataset (no meta/info.json)")
        self.info = _read_json(info_path)
        ensure_digests(self.root)
        integrity.check_present(self.root, "videos/", "video")
        self.version = str(self.info.get("codebase_version", ""))
        if not self.version.startswith(("v2", "v3")):
            raise ThawError(f"'{self.root}' has LeRobot codebase_version {self.version!r}; readable: v2.0, v2.1, v3.0")
        self.fps = float(self.info["fps"])
        features = self.info.get("features", {})
        for key in (state_key, action_key):
            if key not in features:
                raise ThawError(f"dataset '{self.root}' has no feature '{key}'; features: {', '.join(features)}")
        self.state_key, self.action_key = state_key, action_key
        self.features = features
        self.modality = _read_json(self.root / "meta/modality.json") if (self.root / "meta/modality.json").is_file() else None
        # GR00T layouts: keep the named parts of state/action (in the given order); sin-cos the state
        where = f"dataset '{self.root}'"
        self._state_slices = state_layout.part_slices(self.modality, state_parts, "state", where)
        self._action_slices = state_layout.part_slices(self.modality, action_parts, "action", where)
        self._state_sin_cos = bool(state_sin_cos)
        self.cameras = self._camera_names()
        self.tasks = self._read_tasks()
        self.episodes = self._read_episodes()
        self._cache: OrderedDict = OrderedDict()
        # decoded frames are kept for at least `cache_episodes` (episode, camera) pairs, and beyond that
        # for as many as fit in `cache_mb`: a random minibatch touches every episode, so a count alone
        # re-decodes videos at every step once a small-frame dataset has more episodes than it
        # (72 demonstrations of 64 px frames: 2 training steps/s instead of 10)
        self._cache_size = cache_episodes
        self._cache_bytes, self._cache_budget = 0, round(cache_mb * 2**20)
        self._stats: dict | None = None

    # --- metadata -------------------------------------------------------------------------
    @cached_property
    def fingerprint(self) -> str:
        return dataset_fingerprint(self.root)

    def _camera_names(self) -> dict[str, str]:
        """Camera name -> feature key, for every image/video feature."""
        cams = {k.removeprefix(IMAGE_PREFIX): k for k, f in self.features.items() if f.get("dtype") in ("video", "image")}
        for name, spec in ((self.modality or {}).get("video") or {}).items():
            key = spec.get("original_key", IMAGE_PREFIX + name)
            if key in self.features:
                cams[name] = key
        return cams

    def _read_tasks(self) -> dict[int, str]:
        meta = self.root / "meta"
        if (meta / "tasks.parquet").is_file():
            t = _table(meta / "tasks.parquet").to_pydict()
            # lerobot writes the task text as the pandas index ("task" or __index_level_0__)
            text = t.get("task") or t.get("__index_level_0__")
            return dict(zip(map(int, t["task_index"]), map(str, text), strict=True))
        if (meta / "tasks.jsonl").is_file():
            return {int(r["task_index"]): str(r["task"]) for r in _jsonl(meta / "tasks.jsonl")}
        raise ThawError(f"dataset '{self.root}' has neither meta/tasks.parquet nor meta/tasks.jsonl")

    def _task_column(self, names: list[str]) -> str:
        annotation = ((self.modality or {}).get("annotation") or {}).get("human.action.task_description")
        candidates = [(annotation or {}).get("original_key"), TASK_ANNOTATION, "task_index"]
        for c in candidates:
            if c and c in names:
                return c
        raise ThawError(f"dataset '{self.root}' frames have no task_index column")

    def _episode(self, table, row: dict) -> EpisodeRecord:
        col = self._task_column(table.column_names)
        task_ids = table.column(col).to_numpy()
        return EpisodeRecord(
            index=int(row["episode_index"]),
            length=table.num_rows,
            state=self._state(_vectors(table, self.state_key)),
            action=state_layout.select(_vectors(table, self.action_key), self._action_slices),
            frame_index=table.column("frame_index").to_numpy().astype(np.int64),
            instructions=[self.tasks[int(i)] for i in task_ids],
            row=row,
            env_state=_vectors(table, ENV_STATE_KEY) if ENV_STATE_KEY in self.features else None,
        )

    def _state(self, raw: np.ndarray) -> np.ndarray:
        state = state_layout.select(raw, self._state_slices)
        if not self._state_sin_cos:
            return state
        widths = [s.stop - s.start for s in self._state_slices] or [state.shape[1]]
        return state_layout.sin_cos(state, widths)

    def _scalar_columns(self, schema_names: list[str]) -> list[str]:
        return [n for n in schema_names if self.features.get(n, {}).get("dtype") not in ("image", "video")]

    def _read_episodes(self) -> list[EpisodeRecord]:
        meta = self.root / "meta"
        if self.version.startswith("v3"):
            files = sorted((meta / "episodes").glob("chunk-*/file-*.parquet"))
            if not files:
                raise ThawError(f"dataset '{self.root}' (v3.0) has no meta/episodes/*/*.parquet")
            rows = [r for f in files for r in _table(f).to_pylist() if "episode_index" in r]
            rows.sort(key=lambda r: r["episode_index"])
            by_file: dict[tuple[int, int], list[dict]] = {}
            for r in rows:
                by_file.setdefault((r["data/chunk_index"], r["data/file_index"]), []).append(r)
            integrity.verify_many([self.root / self.info["data_path"].format(chunk_index=c, file_index=f)
                                   for c, f in by_file], self.root, "dataset file", lazy=True)
            episodes = []
            for (chunk, file), file_rows in sorted(by_file.items()):
                path = self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)
                table = _table(path, columns=self._scalar_columns(_schema(path).names))
                ep_col = table.column("episode_index").to_numpy()
                for r in file_rows:
                    sel = np.flatnonzero(ep_col == r["episode_index"])
                    episodes.append(self._episode(table.take(sel), r))
            return sorted(episodes, key=lambda e: e.index)
        if not (meta / "episodes.jsonl").is_file():
            raise ThawError(f"dataset '{self.root}' ({self.version}) has no meta/episodes.jsonl")
        episodes = []
        listed = sorted(_jsonl(meta / "episodes.jsonl"), key=lambda r: r["episode_index"])
        integrity.verify_many([self._v2_path("data_path", r["episode_index"]) for r in listed], self.root, "dataset file",
                              lazy=True)
        for r in listed:
            path = self._v2_path("data_path", r["episode_index"])
            table = _table(path, columns=self._scalar_columns(_schema(path).names))
            episodes.append(self._episode(table, r))
        return episodes

    def _v2_path(self, template_key: str, episode_index: int, video_key: str | None = None) -> Path:
        chunk = episode_index // int(self.info.get("chunks_size", 1000))
        rel = self.info[template_key].format(episode_chunk=chunk, episode_index=episode_index, video_key=video_key)
        return self.root / rel

    # --- access ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return sum(e.length for e in self.episodes)

    def resolve_camera(self, view: str, camera_map: dict[str, str] | None = None) -> str:
        """The camera feature key a model view reads; one clear line when it is missing."""
        name = (camera_map or {}).get(view, view)
        if name in self.cameras:
            return self.cameras[name]
        if name in self.features and name in self.cameras.values():
            return name
        raise ThawError(f"dataset '{self.root}' has no camera '{name}' (for view '{view}'); "
                        f"cameras: {', '.join(self.cameras) or 'none'} (map one with data.camera_keys=[{view}=NAME])")

    def frames(self, episode: int, camera_key: str) -> np.ndarray:
        """uint8 [T, H, W, 3] of one camera for the episode at position `episode`."""
        key = (episode, camera_key)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        ep = self.episodes[episode]
        if self.features[camera_key]["dtype"] == "video":
            arr = self._video_frames(ep, camera_key)
        else:
            arr = self._image_frames(ep, camera_key)
        if len(arr) != ep.length:
            raise ThawError(f"dataset '{self.root}': episode {ep.index} camera {camera_key} has {len(arr)} frames, "
                            f"its parquet has {ep.length}")
        self._cache[key] = arr
        self._cache_bytes += arr.nbytes
        while len(self._cache) > self._cache_size and self._cache_bytes > self._cache_budget:
            self._cache_bytes -= self._cache.popitem(last=False)[1].nbytes
        return arr

    def _video_frames(self, ep: EpisodeRecord, key: str) -> np.ndarray:
        if self.version.startswith("v3"):
            r = ep.row
            path = self.root / self.info["video_path"].format(
                video_key=key, chunk_index=r[f"videos/{key}/chunk_index"], file_index=r[f"videos/{key}/file_index"])
            integrity.verify(path, self.root, "video")
            return read_video(path, r[f"videos/{key}/from_timestamp"], r[f"videos/{key}/to_timestamp"], self.fps)
        path = self._v2_path("video_path", ep.index, key)
        integrity.verify(path, self.root, "video")
        return read_video(path, fps=self.fps)

    def _image_frames(self, ep: EpisodeRecord, key: str) -> np.ndarray:
        if self.version.startswith("v3"):
            r = ep.row
            path = self.root / self.info["data_path"].format(chunk_index=r["data/chunk_index"],
                                                             file_index=r["data/file_index"])
            table = _table(path, columns=["episode_index", key])
            table = table.take(np.flatnonzero(table.column("episode_index").to_numpy() == ep.index))
        else:
            table = _table(self._v2_path("data_path", ep.index), columns=[key])
        out = []
        for cell in table.column(key).to_pylist():
            data = cell.get("bytes") if isinstance(cell, dict) else cell
            if data is None:  # image stored as a file next to the dataset
                data = (self.root / cell["path"]).read_bytes()
            out.append(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))
        return np.stack(out)

    def stats(self) -> dict:
        """meta/stats.json for state and action when present, else computed from the frames."""
        if self._stats is None:
            path = self.root / "meta/stats.json"
            stored = _read_json(path) if path.is_file() else {}
            self._stats = {}
            for key, arrays in ((self.state_key, [e.state for e in self.episodes]),
                                (self.action_key, [e.action for e in self.episodes])):
                s = stored.get(key)
                if not s or not all(k in s for k in ("mean", "std", "min", "max", "q01", "q99")):
                    s = compute_stats(np.concatenate(arrays))
                for name, value in s.items():  # NaN statistics would normalise every sample to NaN
                    try:
                        finite = bool(np.all(np.isfinite(np.asarray(value, dtype=np.float64))))
                    except (TypeError, ValueError):
                        finite = True  # not a numeric statistic (names, counts as text): not ours to judge
                    if not finite:
                        raise ThawError(f"dataset '{self.root}': {key} statistic '{name}' in meta/stats.json holds "
                                        "NaN or inf; recompute the statistics (or delete them to have them computed)")
                self._stats[key] = s
        return self._stats

    def describe(self) -> str:
        S, A = self.episodes[0].state.shape[1], self.episodes[0].action.shape[1]
        return (f"{self.root}: LeRobot {self.version}, {len(self)} episodes, {self.num_frames} frames at "
                f"{self.fps:g} Hz, {len(self.tasks)} tasks, cameras {', '.join(self.cameras)}, state {S}, action {A}")
