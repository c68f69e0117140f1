"""The linear probe: R^2 near 1 when the features carry the future position, near 0 when they do not,
and a play corpus that records the moved object's position, read back as LeRobot's environment state."""

import numpy as np
import pytest

from harness.teachers.probe import ProbeData, probe_scores, r2, ridge_fit


def _data(n=400, seed=0):
    rng = np.random.default_rng(seed)
    now = rng.normal(size=(n, 3))
    future = now + rng.normal(size=(n, 3))  # the change is not in the present position
    return ProbeData([(0, i) for i in range(n)], now, future, np.repeat(np.arange(20), n // 20))


def test_features_that_know_the_future_beat_copying_the_present():
    data = _data()
    train, held = np.arange(320), np.arange(320, 400)
    rng = np.random.default_rng(1)
    knows = np.concatenate([data.future + 0.05 * rng.normal(size=data.future.shape), rng.normal(size=(400, 20))], 1)
    blind = rng.normal(size=(400, 23))
    got = probe_scores({"knows": knows, "blind": blind}, data, train, held)
    assert got["knows"]["r2"] > 0.95
    assert got["blind"]["r2"] < 0.1
    # future = now + a change as large as the spread of now: copying the present explains about half
    assert 0.3 < got["copy the present position"]["r2"] < 0.7
    assert got["knows"]["rmse_mm"] < got["copy the present position"]["rmse_mm"] < got["blind"]["rmse_mm"]


def test_r2_is_left_undefined_where_the_held_out_object_stays_still():
    from harness.teachers.probe import scores

    still = np.full((30, 3), 0.5) + 1e-6 * np.arange(30)[:, None]
    got = scores(still, still + 0.01)
    assert got["r2"] is None and got["rmse_mm"] == pytest.approx(10 * np.sqrt(3), rel=1e-6)


def test_ridge_recovers_a_linear_map_and_r2_scores_it():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 5))
    y = x @ rng.normal(size=(5, 3)) + 2.0
    assert r2(y, ridge_fit(x, y, alpha=1e-9)(x)) == pytest.approx(1.0, abs=1e-6)
    assert r2(y, np.broadcast_to(y.mean(0), y.shape)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.sim
def test_a_play_corpus_records_the_moved_objects_position(tmp_path):
    pytest.importorskip("robosuite")
    from harness.config import load_config
    from harness.data.dataset import dataset_from_config
    from harness.data.generate import GenerateSpec, generate

    cfg = load_config("tiny-quick", overrides=[f"data.dataset={tmp_path / 'play'}"])
    spec = GenerateSpec.from_config(cfg, ("lift",), 1, 1, kind="play", max_steps=20)
    generate(tmp_path / "play", spec, progress=False)
    ds = dataset_from_config(cfg)
    ep = ds.source.episodes[0]
    assert ep.env_state is not None and ep.env_state.shape == (ep.length, 3)
    assert 0.7 < float(ep.env_state[0, 2]) < 1.0  # the cube rests on the table (about 0.82 m up)
    demos = GenerateSpec.from_config(cfg, ("lift",), 1, 0, max_steps=120)
    generate(tmp_path / "demo", demos, progress=False)
    from harness.data.lerobot_read import LeRobotDataset

    assert LeRobotDataset(tmp_path / "demo").episodes[0].env_state is None  # demonstrations stay as they were


def test_held_out_episodes_are_spread_over_a_task_ordered_corpus():
    from harness.teachers.world_model import split_episodes

    episode = np.repeat(np.arange(18), 5)  # 3 tasks x 6 episodes, written task by task
    train, held = split_episodes(episode, 0.2)
    held_ids = sorted(set(episode[held].tolist()))
    assert len(held_ids) == 4 and {i // 6 for i in held_ids} == {0, 1, 2}  # every task, not only the last
    assert not set(episode[train].tolist()) & set(held_ids)


@pytest.mark.sim
def test_a_corpus_cap_above_a_tasks_limit_keeps_the_limit(tmp_path):
    pytest.importorskip("robosuite")
    from harness.config import load_config
    from harness.data.generate import GenerateSpec, generate
    from harness.data.lerobot_read import LeRobotDataset

    # the cap is set for the longest tasks; lift's own limit is 120 steps, and a near-random
    # rollout (the third play episode's noise) runs to it
    cfg = load_config("tiny-quick")
    generate(tmp_path / "play", GenerateSpec.from_config(cfg, ("lift",), 3, 1, kind="play", max_steps=400),
             progress=False)
    lengths = [e.length for e in LeRobotDataset(tmp_path / "play").episodes]
    assert max(lengths) <= 120 and len(lengths) == 3
