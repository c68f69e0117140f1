"""The gr1-tabletop suite on real robosuite GR1: each task steps with its ego view, seeds
reproduce, the registry resolves it, and one demo round-trips into a tiny-gr1 training sample.
Default-run parts are a few steps each; the expert success counts are `slow`."""

import numpy as np
import pytest

from harness.errors import ThawError
from harness.sim.registry import BENCHMARKS, get_benchmark

pytest.importorskip("robosuite")

GR1 = get_benchmark("gr1-tabletop")


def test_registry_knows_both_suites_and_rejects_typos():
    assert set(BENCHMARKS) >= {"tabletop-mini", "gr1-tabletop"}
    with pytest.raises(ThawError, match="did you mean 'gr1-tabletop'"):
        get_benchmark("gr1-tabeltop")
    with pytest.raises(ThawError, match="valid tasks: pick-cube-right, pick-cube-left, stack-cube"):
        GR1.resolve_tasks(["pick-cube"])
    with pytest.raises(ThawError, match="no camera view 'wrist'"):
        GR1.check_views(["wrist"])
    assert len(GR1.state_names) == 36 and len(GR1.action_names) == 24


@pytest.mark.parametrize("task", list(GR1.tasks))
def test_each_gr1_task_steps_with_the_ego_view_and_seeded_resets(task):
    env = GR1.make_env(task, image_size=32)
    try:
        obs, _ = env.reset(seed=5)
        first = env.robosuite.sim.get_state().flatten()[1:].copy()
        assert obs["instruction"] in GR1.tasks[task].instructions
        assert obs["state"].shape == (36,) and obs["state"].dtype == np.float32
        assert set(obs["images"]) == {"ego"}
        img = obs["images"]["ego"]
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 1
        for _ in range(3):
            obs, reward, terminated, truncated, _ = env.step(np.zeros(24))
        assert not terminated and not truncated and reward == 0.0
        env.reset(seed=6)
        other = env.robosuite.sim.get_state().flatten()[1:].copy()
        env.reset(seed=5)
        np.testing.assert_array_equal(env.robosuite.sim.get_state().flatten()[1:], first)
        assert not np.array_equal(first, other)  # seeds move the objects
    finally:
        env.close()


def test_objects_start_inside_the_hands_reach():
    """robosuite's own GR1 Lift puts the cube where the hands cannot reach; ours must not."""
    env = GR1.make_env("pick-cube-left", cameras=False)
    try:
        for seed in range(3):
            env.reset(seed)
            cube = env.raw_obs["cube_pos"]
            assert -0.25 <= cube[0] <= -0.13 and 0.15 <= cube[1] <= 0.25
    finally:
        env.close()


def test_gr1_demo_round_trips_into_a_tiny_gr1_sample(tmp_path):
    from harness.config import load_config
    from harness.data.dataset import dataset_from_config
    from harness.data.generate import GenerateSpec, generate
    from harness.data.lerobot_read import LeRobotDataset

    cfg = load_config(preset="tiny-gr1", overrides=[f"data.dataset={tmp_path / 'ds'}", "data.camera_size=32"])
    spec = GenerateSpec.from_config(cfg, tasks=["pick-cube-right"], episodes=1)
    assert spec.benchmark == "gr1-tabletop" and spec.views == ("ego",)
    generate(tmp_path / "ds", spec, progress=False)
    ds = LeRobotDataset(tmp_path / "ds")
    assert ds.info["robot_type"] == "gr1" and ds.info["features"]["action"]["shape"] == [24]
    sample = dataset_from_config(cfg)[0]
    assert sample["images"].shape[0] == 1 and sample["state"].shape == (36,)
    assert sample["actions"].shape == (cfg.model.head.chunk, 24)


@pytest.mark.slow
@pytest.mark.parametrize("task", list(GR1.tasks))
def test_gr1_expert_success_rate(task):
    from harness.data.timing import expert_success

    (row,) = expert_success([task], episodes=50, benchmark="gr1-tabletop", progress=False)
    assert row["rate"] >= 0.9, row


def test_gr1_evaluates_in_process_like_tabletop(tmp_path):
    """The expert through `evaluate` succeeds; a tiny-gr1 student rolls out and is recorded."""
    import dataclasses

    import torch

    from harness import results
    from harness.config import load_config
    from harness.eval.runner import evaluate
    from harness.models.normalization import write_normalization
    from harness.models.policy import QwenGR00T

    cfg = load_config(preset="tiny-gr1", overrides=["align.weight=0"])
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, tasks=("pick-cube-right",), episodes_per_task=1))
    run = evaluate(cfg, "scripted:expert", 0, "local-a", tmp_path / "expert")
    (row,) = results.read_episodes(tmp_path / "expert" / run)
    assert row["success"] and row["suite"] == "gr1-tabletop"

    torch.manual_seed(0)
    QwenGR00T.build(cfg.model, cfg.align).save_pretrained(tmp_path / "policy")
    state = {"mean": [0.0] * 36, "std": [1.0] * 36}
    action = {"min": [-1.0] * 24, "max": [1.0] * 24}
    write_normalization(tmp_path / "policy", {"mode": "mean_std", "stats": state}, {"mode": "min_max", "stats": action})
    short = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, max_steps=6))
    run = evaluate(short, str(tmp_path / "policy"), 0, "local-a", tmp_path / "student")
    (row,) = results.read_episodes(tmp_path / "student" / run)
    assert row["steps"] == 6 and not row["success"]
