"""LeRobot v3.0 write/read, v2.1 and StarVLA-layout reads, stats, chunk sampling, the loader."""

import json

import numpy as np
import pytest
import torch
from lerobot_fixtures import make_episodes, write_v2

from harness.cli import main
from harness.data.dataset import FrameDataset, make_loader, parse_camera_map
from harness.data.episode import Episode
from harness.data.lerobot_read import LeRobotDataset
from harness.data.lerobot_write import write_lerobot_v3
from harness.data.stats import Normalizer, compute_stats
from harness.errors import ThawError


def _episodes(lengths=(5, 12, 3), size=16, seed=0):
    rng = np.random.default_rng(seed)
    return [Episode(f"task {i % 2}", rng.normal(size=(n, 9)).astype(np.float32),
                    rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                    {v: rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
            for i, n in enumerate(lengths)]


@pytest.mark.parametrize("storage", ["video", "image"])
def test_v3_round_trip_is_exact(tmp_path, storage):
    eps = _episodes()
    # a tiny video size limit forces several video files, so from/to timestamps are exercised
    info = write_lerobot_v3(tmp_path / "ds", eps, fps=20, storage=storage, video_file_mb=0.001)
    ds = LeRobotDataset(tmp_path / "ds")
    assert ds.version == "v3.0" and info["total_frames"] == 20 and len(ds) == 3
    assert sorted(ds.tasks.values()) == ["task 0", "task 1"]
    for i, ep in enumerate(eps):
        rec = ds.episodes[i]
        assert rec.index == i and np.array_equal(rec.frame_index, np.arange(len(ep)))
        np.testing.assert_array_equal(rec.state, ep.state)
        np.testing.assert_array_equal(rec.action, ep.action)
        assert rec.instructions == [ep.instruction] * len(ep)
        for view, frames in ep.images.items():
            np.testing.assert_array_equal(ds.frames(i, ds.resolve_camera(view)), frames)
    if storage == "video":
        assert len(list((tmp_path / "ds/videos/observation.images.wrist").rglob("*.mp4"))) == 3


def test_v3_layout_matches_lerobot(tmp_path):
    write_lerobot_v3(tmp_path / "ds", _episodes(), fps=20)
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"]["observation.images.agentview"]["dtype"] == "video"
    assert (tmp_path / "ds/meta/tasks.parquet").is_file()
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "ds/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["dataset_from_index"] for r in rows] == [0, 5, 17]
    assert rows[1]["videos/observation.images.wrist/from_timestamp"] == pytest.approx(5 / 20)
    stats = json.loads((tmp_path / "ds/meta/stats.json").read_text())
    assert len(stats["action"]["q99"]) == 7


def test_v21_fixture_loads(tmp_path):
    eps = make_episodes()
    ds = LeRobotDataset(write_v2(tmp_path / "v21", eps))
    assert ds.version == "v2.1" and len(ds) == 2 and set(ds.cameras) == {"image", "wrist_image"}
    for i, e in enumerate(eps):
        np.testing.assert_array_equal(ds.episodes[i].state, e["state"])
        np.testing.assert_array_equal(ds.frames(i, ds.resolve_camera("wrist_image")), e["cams"]["wrist_image"])
        assert ds.episodes[i].instructions[0] == e["task"]


def test_starvla_layout_loads_with_modality_names(tmp_path):
    eps = make_episodes(lengths=(4, 7))
    ds = LeRobotDataset(write_v2(tmp_path / "libero", eps, version="v2.0", starvla=True))
    # modality.json names the views; the task text comes from the annotation column, not task_index=0
    assert {"primary_image", "wrist_image"} <= set(ds.cameras)
    assert [e.instructions[0] for e in ds.episodes] == [e["task"] for e in eps]
    fds = FrameDataset(ds, ("agentview", "wrist"), chunk=4, image_size=16,
                       camera_map=parse_camera_map(["agentview=primary_image", "wrist=wrist_image"]))
    s = fds[0]
    assert s["images"].shape == (2, 16, 16, 3) and s["state"].shape == (8,)


def test_bad_inputs_give_one_clear_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ThawError, match="not a LeRobot dataset"):
        LeRobotDataset(tmp_path / "empty")
    write_lerobot_v3(tmp_path / "ds", _episodes(), fps=20)
    ds = LeRobotDataset(tmp_path / "ds")
    with pytest.raises(ThawError, match="no camera 'side'.*cameras: agentview, wrist"):
        FrameDataset(ds, ("agentview", "side"), chunk=2)
    assert main(["data", "info", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a LeRobot dataset" in err[0]
    assert main(["data", "generate", "--tasks", "lift,juggle", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown task 'juggle'" in err[0] and "lift, stack, can-to-bin" in err[0]


def test_chunks_pad_at_episode_end(tmp_path):
    eps = _episodes(lengths=(5, 3))
    write_lerobot_v3(tmp_path / "ds", eps, fps=20)
    fds = FrameDataset(LeRobotDataset(tmp_path / "ds"), ("agentview", "wrist"), chunk=4)
    assert len(fds) == 8
    s = fds[3]  # frame 3 of episode 0 (length 5): steps 3, 4 real, then two pads repeating a[4]
    assert (s["trajectory_id"], s["base_index"]) == (0, 3)
    np.testing.assert_array_equal(s["action_is_pad"], [False, False, True, True])
    np.testing.assert_array_equal(s["actions"], eps[0].action[[3, 4, 4, 4]])
    s = fds[5]
    assert (s["trajectory_id"], s["base_index"]) == (1, 0)
    np.testing.assert_array_equal(s["images"][1], eps[1].images["wrist"][0])


def test_normalizer_round_trip_and_ranges():
    rng = np.random.default_rng(0)
    x = rng.normal(3, 2, size=(500, 4))
    x[:, 3] = 1.0  # a constant dimension must not blow up
    stats = compute_stats(x)
    for mode in ("mean_std", "min_max"):
        n = Normalizer(stats, mode)
        y = n.normalize(x)
        assert np.isfinite(y).all() and np.allclose(y[:, 3], 0)
        np.testing.assert_allclose(n.unnormalize(y), x, atol=1e-4)
    y = Normalizer(stats, "min_max").normalize(x)
    assert y[:, :3].min() == pytest.approx(-1, abs=1e-5) and y[:, :3].max() == pytest.approx(1, abs=1e-5)
    assert np.abs(Normalizer(stats, "q01_q99").normalize(x)).max() <= 1.0
    np.testing.assert_allclose(Normalizer(stats, "mean_std").normalize(x)[:, :3].mean(0), 0, atol=1e-5)


def test_loader_yields_batches_deterministically(tmp_path):
    write_lerobot_v3(tmp_path / "ds", _episodes(lengths=(6, 7, 5), size=16), fps=20)
    fds = FrameDataset(LeRobotDataset(tmp_path / "ds"), ("agentview", "wrist"), chunk=8, image_size=32,
                       state_norm="mean_std", action_norm="min_max")
    batch = next(iter(make_loader(fds, batch_size=4, seed=0)))
    assert batch["images"].dtype == torch.uint8 and batch["images"].shape == (4, 2, 32, 32, 3)
    assert batch["state"].shape == (4, 9) and batch["actions"].shape == (4, 8, 7)
    assert batch["trajectory_id"].dtype == torch.int64 and len(batch["instruction"]) == 4

    def order(seed):
        return [(int(t), int(b)) for bt in make_loader(fds, 5, seed=seed)
                for t, b in zip(bt["trajectory_id"], bt["base_index"], strict=True)]

    assert order(1) == order(1) and order(1) != order(2)
    assert sorted(order(1)) == sorted((e, f) for e, n in enumerate((6, 7, 5)) for f in range(n))


def test_data_show_writes_png(tmp_path, capsys):
    write_lerobot_v3(tmp_path / "ds", _episodes(size=16), fps=20)
    out = tmp_path / "strip.png"
    assert main(["data", "show", str(tmp_path / "ds"), "--episode", "1", "--frames", "4", "--out", str(out)]) == 0
    from PIL import Image

    img = Image.open(out)
    assert img.width == 4 * 16 * 2 and img.height == 2 * 16 * 2 + 14  # 4 frames x 2 views, scaled 2x
    assert main(["data", "show", str(tmp_path / "ds"), "--episode", "9", "--out", str(out)]) == 2


def test_decoded_frames_stay_cached_within_the_memory_budget_beyond_the_count(tmp_path, monkeypatch):
    write_lerobot_v3(tmp_path / "ds", _episodes(lengths=(4, 4, 4, 4), size=16), fps=20, storage="image")
    decoded = []
    real = LeRobotDataset._image_frames
    monkeypatch.setattr(LeRobotDataset, "_image_frames", lambda self, ep, key: decoded.append(ep.index) or real(self, ep, key))
    one = 4 * 16 * 16 * 3  # bytes of one (episode, camera)'s frames
    # a count of 2 alone would re-decode at every visit of 4 episodes; a budget of all 4 keeps them
    ds = LeRobotDataset(tmp_path / "ds", cache_episodes=2, cache_mb=4 * one / 2**20)
    cam = ds.resolve_camera("wrist")
    for _ in range(3):
        for i in range(4):
            ds.frames(i, cam)
    assert decoded == [0, 1, 2, 3]
    # a budget of 3 episodes' frames (and a count of 2): the oldest goes, and comes back decoded again
    decoded.clear()
    ds = LeRobotDataset(tmp_path / "ds", cache_episodes=2, cache_mb=3 * one / 2**20)
    for i in (0, 1, 2, 3, 1, 0):
        ds.frames(i, cam)
    assert decoded == [0, 1, 2, 3, 0]
    assert ds._cache_bytes == sum(a.nbytes for a in ds._cache.values()) == 3 * one
