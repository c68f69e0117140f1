"""RoboCasa-GR1 client: the observation and action layouts (always), the package's own gym
registry (`robocasa`: needs the environment `thaw env robocasa-gr1` makes), and an evaluation of
a served tiny policy (`robocasa`: also needs the meshes RoboCasa downloads from a hub)."""

import json
import subprocess

import numpy as np
import pytest
from helpers import benchmark_python

from harness.benchmarks import robocasa as registry
from harness.robocasa.client import action_parts, observation
from harness.robocasa.setup import create_env


def _groot_obs(rng):
    obs = {f"state.{name}": rng.uniform(-2, 2, n).astype(np.float32) for name, n in registry.ACTION_PARTS}
    obs[registry.VIDEO_KEY] = rng.integers(0, 255, (256, 256, 3), dtype=np.uint8)
    obs[registry.INSTRUCTION_KEY] = "unlocked_waist: pick the cup and place it in the drawer"
    return obs


def test_observation_is_the_ego_view_and_per_part_sin_cos_state():
    rng = np.random.default_rng(0)
    raw = _groot_obs(rng)
    obs = observation(raw)
    assert obs["state"].shape == (registry.STATE_DIM,) and obs["state"].dtype == np.float32
    np.testing.assert_array_equal(obs["images"]["ego"], raw[registry.VIDEO_KEY])
    left = raw["state.left_arm"].astype(np.float64)
    np.testing.assert_allclose(obs["state"][:14], np.concatenate([np.sin(left), np.cos(left)]), rtol=1e-6)
    waist = raw["state.waist"].astype(np.float64)
    np.testing.assert_allclose(obs["state"][-6:], np.concatenate([np.sin(waist), np.cos(waist)]), rtol=1e-6)
    assert obs["instruction"].startswith("unlocked_waist: ")
    raw["state.waist"] = raw["state.waist"][:2]
    with pytest.raises(Exception, match="'state.waist' has 2 values, the GR1 arms\\+waist layout has 3"):
        observation(raw)


def test_a_29d_action_is_split_into_the_wrappers_five_parts_and_other_sizes_are_named():
    parts = action_parts(np.arange(29))
    assert list(parts) == ["action.left_arm", "action.right_arm", "action.left_hand", "action.right_hand",
                           "action.waist"]
    np.testing.assert_array_equal(np.concatenate(list(parts.values())), np.arange(29))
    assert parts["action.waist"].tolist() == [26, 27, 28]
    with pytest.raises(Exception, match="returned 7-D actions; RoboCasa-GR1 takes 29-D"):
        action_parts(np.zeros(7))


def test_bad_task_fails_in_one_line_before_any_robocasa_import(tmp_path, capsys):
    from harness.robocasa.client import main

    assert main(["--out", str(tmp_path), "--checkpoint-id", "x", "--tasks", "PnPCupToDrawerClosed"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "did you mean 'PnPCupToDrawerClose'" in err


def test_env_commands_install_the_pypi_repack_or_a_source_tree(tmp_path):
    pypi = create_env(tmp_path / "env", dry_run=True)
    assert pypi[0][1:3] == ["-m", "venv"] and "praxis-robocasa-gr1" in pypi[1]
    assert pypi[-1][-3:-1] == ["--no-deps", "-e"]  # this project, without the harness's pins
    source = create_env(tmp_path / "env", dry_run=True, source=tmp_path / "robocasa-gr1-tabletop-tasks")
    assert str((tmp_path / "robocasa-gr1-tabletop-tasks").resolve()) in source[1]


@pytest.mark.robocasa
def test_registry_ids_are_the_packages_gym_ids():
    """Every paper task the installed release defines is registered under the id the client uses;
    the six articulated-receptacle tasks are in every release."""
    code = ("import json, gymnasium as gym, importlib; from harness.benchmarks import robocasa as registry;"
            "importlib.import_module(registry.package() + '.utils.gym_utils.gymnasium_groot');"
            "print(json.dumps(sorted(k for k in gym.registry if k.startswith(registry.ENV_PREFIX))))")
    out = subprocess.run([str(benchmark_python("robocasa-gr1")), "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    ids = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert {registry.env_id(t) for t in registry.TASKS[:6]} <= ids
    assert all(i.endswith(registry.ENV_SUFFIX) for i in ids if "GR1ArmsAndWaistFourierHands" in i)


@pytest.mark.robocasa
def test_client_says_which_meshes_are_missing_or_evaluates_a_served_tiny_policy(tmp_path):
    from eval_fixtures import save_tiny_policy

    from harness import results
    from harness.eval.policies import PolicyRunner
    from harness.eval.server import PolicyServer

    python = benchmark_python("robocasa-gr1")
    save_tiny_policy(tmp_path / "policy", preset="robocasa-gr1-tiny")
    server = PolicyServer(PolicyRunner(tmp_path / "policy"), "127.0.0.1", 0)
    port = server.start_in_thread()
    try:
        out = subprocess.run([str(python), "-m", "harness.robocasa.client", "--url", f"ws://127.0.0.1:{port}",
                              "--out", str(tmp_path / "store"), "--checkpoint-id", "tiny", "--tasks",
                              "PnPCupToDrawerClose", "--episodes", "2", "--max-steps", "40", "--run-id", "eval-rc"],
                             capture_output=True, text=True, timeout=1800)
    finally:
        server.stop()
    if out.returncode == 2 and "meshes are not installed" in out.stderr:
        (error,) = [line for line in out.stderr.splitlines() if line.startswith("error:")]  # robosuite warns too
        assert "download_tabletop_assets" in error
        assert not (tmp_path / "store").exists()  # nothing half-written before the check
        pytest.skip(error)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = results.read_episodes(tmp_path / "store" / "eval-rc")
    assert [r["episode"] for r in rows] == [0, 1] and all(r["steps"] <= 40 for r in rows)
    assert results.read_eval(tmp_path / "store" / "eval-rc").complete


def test_gr00t_layout_dataset_gives_the_58d_state_the_client_sends_and_trains(tmp_path):
    """The RoboCasa-GR1 presets read a GR00T GR1 dataset (44-D, 8 named parts) as 58-D sin-cos
    state and 29-D action, the same vectors the client builds from the simulator's observation."""
    from lerobot_fixtures import GR1_PARTS, write_gr1

    from harness.config import load_config
    from harness.data.dataset import dataset_from_config
    from harness.robocasa.client import sin_cos_state
    from harness.train.loop import train

    root = write_gr1(tmp_path / "gr1")
    cfg = load_config("robocasa-gr1-tiny", overrides=["align.weight=0", f"data.dataset={root}", "train.steps=2",
                                                      "train.batch_size=2", "train.per_device_batch=2",
                                                      "track.wandb=disabled"])
    ds = dataset_from_config(cfg)
    ep = ds.source.episodes[0]
    assert ep.state.shape[1] == registry.STATE_DIM and ep.action.shape[1] == registry.ACTION_DIM
    offsets = np.cumsum([0] + [n for _, n in GR1_PARTS])
    start = {name: int(o) for (name, _), o in zip(GR1_PARTS, offsets, strict=False)}
    import pyarrow.parquet as pq

    table = pq.read_table(root / "data/chunk-000/episode_000000.parquet")
    raw = np.array(table.column("observation.state").to_pylist(), dtype=np.float32)
    raw_action = np.array(table.column("action").to_pylist(), dtype=np.float32)
    for t in (0, len(raw) - 1):
        obs = {f"state.{name}": raw[t, start[name]:start[name] + n] for name, n in registry.ACTION_PARTS}
        np.testing.assert_allclose(ep.state[t], sin_cos_state(obs), rtol=1e-6, atol=1e-6)
        expected = np.concatenate([raw_action[t, start[name]:start[name] + n] for name, n in registry.ACTION_PARTS])
        np.testing.assert_array_equal(ep.action[t], expected)
    with pytest.raises(Exception, match="no state part 'left_ram' .did you mean 'left_arm'"):
        dataset_from_config(load_config("robocasa-gr1-tiny", overrides=[
            "align.weight=0", f"data.dataset={root}", "data.state_parts=[left_ram]"]))
    train(cfg, run_dir=tmp_path / "run", progress=False)
    norm = json.loads(next((tmp_path / "run").rglob("normalization.json")).read_text())
    assert len(norm["state"]["stats"]["mean"]) == 58 and len(norm["action"]["stats"]["mean"]) == 29
