"""Bring a LeRobot v3.0 dataset's statistics up to what LeRobot's tools read, in place.

Datasets the harness wrote before it kept camera statistics have stats.json with state and action
only and no per-episode `stats/*` columns: LeRobot's trainer then fails on the first camera, and
`lerobot-edit-dataset` writes empty stats. This recomputes every feature's per-episode statistics
(harness.data.lerobot_stats, cameras from sampled decoded frames) into meta/episodes and stats.json.
Each file is replaced atomically (the episode tables first, stats.json last), so a killed upgrade
leaves every file whole, and running it again finishes it; a run over a current dataset changes nothing.
The dataset's fingerprint changes with its meta/ files: teacher caches built on the old one are refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harness.data import lerobot_stats
from harness.data.lerobot_read import LeRobotDataset, _table, dataset_fingerprint
from harness.data.lerobot_write import dataset_stats
from harness.errors import ThawError
from harness.io import atomic_write, atomic_write_json, read_json_file

NOT_STATS = ("string",)
CAMERAS = ("image", "video")


def _values(column: pa.ChunkedArray) -> np.ndarray:
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        return np.asarray(column.to_pylist(), dtype=np.float64)
    return column.to_numpy()


def upgrade_stats(root: str | Path) -> dict:
    """Recompute the statistics of dataset `root`; -> {episodes, features, fingerprint_before/after}."""
    root = Path(root)
    ds = LeRobotDataset(root)
    if not ds.version.startswith("v3"):
        raise ThawError(f"dataset '{root}' is LeRobot {ds.version}; statistics are upgraded for v3.0 only "
                        f"(LeRobot's own converter makes v3.0 from v2.1)")
    before = dataset_fingerprint(root)
    features = ds.info["features"]
    cams = [k for k, f in features.items() if f.get("dtype") in CAMERAS]
    numeric = [k for k, f in features.items() if f.get("dtype") not in (*CAMERAS, *NOT_STATS)]
    per_episode: dict[int, dict] = {}
    states, actions = [], []
    for pos, ep in enumerate(ds.episodes):
        r = ep.row
        path = root / ds.info["data_path"].format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"])
        table = _table(path, columns=list(dict.fromkeys(["episode_index", *numeric])))
        table = table.take(np.flatnonzero(table.column("episode_index").to_numpy() == ep.index))
        columns = {k: _values(table.column(k)) for k in numeric}
        per_episode[ep.index] = lerobot_stats.episode_stats(columns, {k: ds.frames(pos, k) for k in cams})
        states.append(columns.get("observation.state"))
        actions.append(columns.get("action"))
    meta = root / "meta"
    for path in sorted((meta / "episodes").glob("chunk-*/file-*.parquet")):
        rows = pq.read_table(path).to_pylist()
        for row in rows:
            for key in [k for k in row if k.startswith("stats/")]:
                del row[key]
            if row.get("episode_index") in per_episode:
                row.update(lerobot_stats.episode_columns(per_episode[row["episode_index"]]))
        table = pa.Table.from_pylist(rows)
        atomic_write(path, lambda tmp, t=table: pq.write_table(t, tmp))
    ordered = [per_episode[e.index] for e in ds.episodes]
    stats = dataset_stats(ordered, None if any(x is None for x in states) else np.concatenate(states),
                          None if any(x is None for x in actions) else np.concatenate(actions))
    stored = read_json_file(meta / "stats.json", "dataset stats") if (meta / "stats.json").is_file() else {}
    atomic_write_json(meta / "stats.json", {**stored, **stats})
    return {"episodes": len(ordered), "features": sorted(ordered[0]) if ordered else [],
            "fingerprint_before": before, "fingerprint_after": dataset_fingerprint(root)}
