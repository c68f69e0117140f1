"""LeRobot's own tools on harness datasets, unchanged: the full `lerobot` 0.4.4 package in its own
environment (`pip install lerobot` resolves a CUDA torch 2.10 with its nvidia-* wheels, about 8 GB:
the first build of .compat-envs/lerobot-train takes about 20 minutes, later runs reuse it).

- the harness's statistics equal LeRobot's own functions (except the camera std, see
  harness.data.lerobot_stats);
- `lerobot-edit-dataset` deletes an episode of a harness dataset, writing non-empty statistics, and
  both the harness and LeRobot read the result;
- `lerobot-train` trains ACT for two steps on CPU on a harness dataset with its default
  normalisation (camera statistics from meta/stats.json). The one flag beyond the dataset and the
  step budget: no ImageNet backbone weights (they would be downloaded).
"""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from compat_envs import compat_python, run_script

from harness.data import lerobot_stats as ls
from harness.data.episode import Episode
from harness.data.lerobot_read import LeRobotDataset
from harness.data.lerobot_write import write_lerobot_v3

pytestmark = [pytest.mark.compat, pytest.mark.skipif(
    not os.environ.get("THAW_COMPAT_LEROBOT_TRAIN"),
    reason="opt-in (its environment is about 8 GB): bash .ci/lerobot-train, or THAW_COMPAT_LEROBOT_TRAIN=1")]


def _dataset(root, lengths=(20, 16, 18)):
    rng = np.random.default_rng(0)
    eps = [Episode(f"task {i % 2}", rng.normal(size=(n, 8)).astype(np.float32), rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                   {v: rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
           for i, n in enumerate(lengths)]
    write_lerobot_v3(root, eps, fps=20)  # video, as `thaw data generate` writes it
    return eps


def _tool(python: Path, name: str, *args: str, cwd: Path, timeout=900):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(cwd / "hf-home")}
    out = subprocess.run([str(python.parent / name), *args], capture_output=True, text=True, env=env, cwd=cwd,
                         timeout=timeout)
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    return out


def test_harness_statistics_equal_lerobots_own(tmp_path):
    python = compat_python("lerobot-train")
    rng = np.random.default_rng(1)
    arrays = {"state": rng.normal(size=(37, 5)), "timestamp": np.arange(37) / 20.0,
              "frames": rng.integers(0, 256, (130, 40, 48, 3), dtype=np.uint8),
              "large": rng.integers(0, 256, (5, 320, 310, 3), dtype=np.uint8)}
    np.savez(tmp_path / "in.npz", **arrays)
    run_script(python, "lerobot_tools_run.py", "stats", str(tmp_path / "in.npz"), str(tmp_path / "theirs.json"))
    theirs = json.loads((tmp_path / "theirs.json").read_text())
    for key, x in arrays.items():
        ours = ls.image_stats(x) if x.ndim == 4 else ls.vector_stats(x)
        for stat, value in theirs[key].items():
            if x.ndim == 4 and stat == "std":
                assert np.allclose(value, 0)  # LeRobot 0.4.4 squares uint8 pixels (wraps at 256)
                picked = x[ls.sample_indices(len(x))]
                step = int(max(x.shape[1:3]) / 150) if max(x.shape[1:3]) >= 300 else 1
                expected = picked[:, ::step, ::step].reshape(-1, 3).astype(np.float64).std(0) / 255
                np.testing.assert_allclose(ours[stat].ravel(), expected, rtol=1e-9)
                continue
            np.testing.assert_allclose(ours[stat], np.asarray(value), rtol=1e-9, atol=1e-12, err_msg=f"{key}/{stat}")


def test_lerobot_edit_dataset_deletes_an_episode_both_read_the_result(tmp_path):
    python = compat_python("lerobot-train")
    eps = _dataset(tmp_path / "ds")
    _tool(python, "lerobot-edit-dataset", "--repo_id", "local/ds", "--root", str(tmp_path / "ds"),
          "--new_repo_id", "local/edited", "--operation.type", "delete_episodes", "--operation.episode_indices", "[1]",
          cwd=tmp_path)
    edited = tmp_path / "ds" / "local" / "edited"
    stats = json.loads((edited / "meta/stats.json").read_text())
    assert stats and np.asarray(stats["observation.images.agentview"]["mean"]).shape == (3, 1, 1)
    ours = LeRobotDataset(edited)
    assert [e.length for e in ours.episodes] == [len(eps[0]), len(eps[2])]
    np.testing.assert_array_equal(ours.episodes[1].action, eps[2].action)
    assert ours.frames(1, ours.cameras["agentview"]).shape == (len(eps[2]), 64, 64, 3)
    assert sorted(ours.stats()) == ["action", "observation.state"]
    theirs = run_script(python, "lerobot_tools_run.py", "read", str(edited))
    assert theirs == {"episodes": 2, "frames": len(eps[0]) + len(eps[2]), "last_episode": 1,
                      "image_shape": [3, 64, 64], "camera_std_shape": [3, 1, 1]}


def test_lerobot_train_runs_on_a_harness_dataset(tmp_path):
    python = compat_python("lerobot-train")
    _dataset(tmp_path / "ds")
    out = _tool(python, "lerobot-train", "--dataset.repo_id=local/ds", f"--dataset.root={tmp_path / 'ds'}",
                "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
                "--policy.pretrained_backbone_weights=null", "--steps=2", "--batch_size=2", "--num_workers=0",
                "--save_checkpoint=false", f"--output_dir={tmp_path / 'out'}", "--wandb.enable=false", cwd=tmp_path)
    assert "End of training" in out.stdout + out.stderr
