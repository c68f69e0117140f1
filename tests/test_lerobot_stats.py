"""Statistics LeRobot's tools read: every feature per episode (stats/<feature>/<stat> columns) and
combined in meta/stats.json, cameras from sampled frames with shape (3,1,1); `thaw data stats`
upgrades a dataset written without them, in place, to what the writer writes now."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from harness.cli import main as thaw
from harness.data import lerobot_stats as ls
from harness.data.episode import Episode
from harness.data.lerobot_read import LeRobotDataset
from harness.data.lerobot_write import write_lerobot_v3

FEATURES = ("observation.images.agentview", "observation.images.wrist", "observation.state", "action",
            "timestamp", "frame_index", "episode_index", "index", "task_index")
STATS = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")


def _episodes(lengths=(12, 150, 7)):
    rng = np.random.default_rng(0)
    return [Episode(f"task {i % 2}", rng.normal(size=(n, 9)).astype(np.float32),
                    rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                    {v: rng.integers(0, 256, (n, 24, 32, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
            for i, n in enumerate(lengths)]


def _episode_table(root):
    return pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()


def test_writer_keeps_every_features_stats_per_episode_and_combined(tmp_path):
    eps = _episodes()
    write_lerobot_v3(tmp_path / "ds", eps, fps=20)
    rows = _episode_table(tmp_path / "ds")
    for row, ep in zip(rows, eps, strict=True):
        assert {f"stats/{f}/{s}" for f in FEATURES for s in STATS} <= set(row)
        cam = ep.images["agentview"]
        picked = cam[ls.sample_indices(len(cam))]
        assert row["stats/observation.images.agentview/count"] == [len(picked)]
        assert len(picked) == min(len(cam), 100)
        mean = np.asarray(row["stats/observation.images.agentview/mean"])
        assert mean.shape == (3, 1, 1)
        np.testing.assert_allclose(mean.ravel(), picked.reshape(-1, 3).mean(0) / 255, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(row["stats/observation.images.agentview/std"]).ravel(),
                                   picked.reshape(-1, 3).std(0) / 255, rtol=1e-9)
        np.testing.assert_allclose(row["stats/action/max"], ep.action.max(0), rtol=1e-6)
        assert row["stats/index/count"] == [len(ep)] and np.asarray(row["stats/timestamp/mean"]).shape == (1,)
    stats = json.loads((tmp_path / "ds/meta/stats.json").read_text())
    assert set(stats) == set(FEATURES) and all(set(STATS) <= set(stats[f]) for f in FEATURES)
    cam = stats["observation.images.wrist"]
    assert np.asarray(cam["std"]).shape == (3, 1, 1) and cam["count"] == [12 + 100 + 7]
    # state and action keep the exact statistics the harness normalises with
    state = np.concatenate([e.state for e in eps]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["q99"], np.quantile(state, 0.99, axis=0))
    assert stats["observation.state"]["count"] == [len(state)]


def test_histogram_quantiles_interpolate_within_the_bin():
    x = np.arange(1000, dtype=np.float64)
    s = ls.vector_stats(x)
    # the value of rank q*N, read off the histogram: between the (q*N-1)-th and the (q*N)-th of 0..999
    for q, rank in (("q01", 10), ("q10", 100), ("q50", 500), ("q90", 900), ("q99", 990)):
        assert rank - 1 <= s[q][0] <= rank, (q, s[q])
    one = ls.vector_stats(np.array([[3.0, 4.0]]))  # fewer than two values: quantiles are the mean
    assert one["q50"].tolist() == [3.0, 4.0] and one["count"].tolist() == [1]


def _strip_stats(root):
    """What a dataset written before camera statistics looks like."""
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    rows = [{k: v for k, v in r.items() if not k.startswith("stats/")} for r in pq.read_table(path).to_pylist()]
    pq.write_table(pa.Table.from_pylist(rows), path)
    stats = json.loads((root / "meta/stats.json").read_text())
    keep = ("mean", "std", "min", "max", "q01", "q99", "count")
    (root / "meta/stats.json").write_text(json.dumps({k: {s: stats[k][s] for s in keep}
                                                      for k in ("observation.state", "action")}))


@pytest.mark.parametrize("storage", ["video", "image"])
def test_data_stats_upgrades_an_old_dataset_in_place(tmp_path, storage, capsys):
    eps = _episodes((12, 30))
    write_lerobot_v3(tmp_path / "new", eps, fps=20, storage=storage)
    write_lerobot_v3(tmp_path / "old", eps, fps=20, storage=storage)
    _strip_stats(tmp_path / "old")
    before = LeRobotDataset(tmp_path / "old").fingerprint
    assert thaw(["data", "stats", str(tmp_path / "old")]) == 0
    assert "teacher caches built on the old one must be rebuilt" in capsys.readouterr().out
    new_rows, old_rows = _episode_table(tmp_path / "new"), _episode_table(tmp_path / "old")
    assert new_rows == old_rows  # lossless frames: what the writer computes now, column for column
    assert json.loads((tmp_path / "new/meta/stats.json").read_text()) == \
        json.loads((tmp_path / "old/meta/stats.json").read_text())
    ds = LeRobotDataset(tmp_path / "old")
    assert ds.fingerprint != before and len(ds) == 2
    stamp = {p: p.read_bytes() for p in (tmp_path / "old/meta").rglob("*") if p.is_file()}
    assert thaw(["data", "stats", str(tmp_path / "old")]) == 0  # a current dataset: nothing changes
    assert {p: p.read_bytes() for p in stamp} == stamp


def test_data_stats_refuses_what_it_cannot_upgrade(tmp_path, capsys):
    assert thaw(["data", "stats", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
