"""LeRobot's own dataset code (lerobot-dataset 0.4.4, in its own environment with its torch pair)
and the harness's datasets, both ways: LeRobot's LeRobotDataset opens a harness-written v3.0
dataset offline with the right task strings, lengths and frames, and the harness reads a dataset
LeRobot's own writer made (AV1 videos)."""

import hashlib

import numpy as np
import pytest
from compat_envs import compat_python, run_script

from harness.data.episode import Episode
from harness.data.lerobot_read import LeRobotDataset
from harness.data.lerobot_write import write_lerobot_v3

pytestmark = pytest.mark.compat
TASKS = ("pick up the red cube", "stack the blocks", "put the can in the bin")


def test_lerobot_reads_a_harness_written_dataset(tmp_path):
    python = compat_python("lerobot")
    rng = np.random.default_rng(0)
    lengths = (12, 10, 7, 9)
    eps = [Episode(TASKS[i % 3], rng.normal(size=(n, 9)).astype(np.float32), rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                   {v: rng.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
           for i, n in enumerate(lengths)]
    write_lerobot_v3(tmp_path / "ds", eps, fps=20)  # lossless video, as `thaw data generate` writes it
    picks = [0, 11, 12, 25, 37]
    out = run_script(python, "lerobot_read_run.py", str(tmp_path / "ds"), ",".join(map(str, picks)),
                     env={"VIDEO_BACKEND": "torchcodec"})
    assert (out["episodes"], out["frames"], out["fps"]) == (4, sum(lengths), 20)
    assert out["tasks"] == list(TASKS)
    ours = LeRobotDataset(tmp_path / "ds")
    starts = np.cumsum((0, *lengths))
    for row in out["rows"]:
        e = int(np.searchsorted(starts, row["index"], side="right") - 1)
        t = row["index"] - starts[e]
        assert (row["episode"], row["frame"]) == (e, t)
        assert row["task"] == eps[e].instruction == ours.episodes[e].instructions[t]
        np.testing.assert_array_equal(np.asarray(row["state"], np.float32), eps[e].state[t])
        for view in ("agentview", "wrist"):
            frame = ours.frames(e, ours.cameras[view])[t]
            assert np.array_equal(frame, eps[e].images[view][t])  # lossless: what was written
            assert row["images"][f"observation.images.{view}"] == hashlib.sha256(frame.tobytes()).hexdigest()[:16]


def test_the_harness_reads_a_lerobot_written_dataset(tmp_path):
    python = compat_python("lerobot")
    written = run_script(python, "lerobot_write_run.py", str(tmp_path / "lw"))
    ds = LeRobotDataset(tmp_path / "lw")
    assert [e.length for e in ds.episodes] == written["lengths"]
    assert [e.instructions[0] for e in ds.episodes] == written["tasks"]
    np.testing.assert_array_equal(np.concatenate([e.state for e in ds.episodes]),
                                  np.asarray(written["states"], np.float32))
    assert set(ds.cameras) == {"image", "wrist_image"}
    for e, n in enumerate(written["lengths"]):
        assert ds.frames(e, ds.cameras["image"]).shape == (n, 32, 32, 3)
