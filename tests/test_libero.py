"""LIBERO: the registry matches the paper (always) and LIBERO's own task registry (`libero`:
needs the environment `thaw env libero` makes); the client evaluates a tiny served policy on one
task of each suite and writes records (`libero`: also needs LIBERO's 3D assets)."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness.errors import ThawError
from harness.libero import registry
from harness.libero.client import observation
from harness.libero.setup import DEFAULT_ENV, assets_problem

ENV_PYTHON = Path(os.environ.get("THAW_LIBERO_PYTHON", DEFAULT_ENV / "bin" / "python"))


def test_registry_matches_the_paper_protocol():
    assert list(registry.SUITES) == ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
    assert {s.name: s.max_steps for s in registry.SUITES.values()} == {
        "libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
    assert all(s.n_tasks == 10 for s in registry.SUITES.values()) and registry.EPISODES_PER_TASK == 50
    assert registry.STATE_DIM == 8 and registry.ACTION_DIM == 7 and registry.VIEWS == ("agentview", "wrist")
    with pytest.raises(ThawError, match="did you mean 'libero_goal'"):
        registry.get_suite("libero_gaol")


def test_client_observation_flips_images_and_builds_the_8d_state():
    img = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    raw = {"agentview_image": img, "robot0_eye_in_hand_image": img, "robot0_eef_pos": np.ones(3),
           "robot0_eef_quat": np.array([0.0, 0.0, np.sin(0.5), np.cos(0.5)]), "robot0_gripper_qpos": np.array([0.02, -0.02])}
    obs = observation(raw, "put the bowl on the plate", ("agentview", "wrist"))
    np.testing.assert_array_equal(obs["images"]["agentview"], img[::-1, ::-1])
    np.testing.assert_allclose(obs["state"], [1, 1, 1, 0, 0, 1.0, 0.02, -0.02], atol=1e-6)  # 1 rad about z


def test_missing_libero_says_how_to_get_it():
    if not ENV_PYTHON.exists():
        problem = assets_problem()
        assert problem is None or "thaw env libero" in problem or "assets" in problem


def _libero_env() -> Path:
    if not ENV_PYTHON.exists():
        pytest.skip(f"no LIBERO environment at {ENV_PYTHON}: create it with `thaw env libero` "
                    "(or set THAW_LIBERO_PYTHON)")
    return ENV_PYTHON


@pytest.mark.libero
def test_registry_matches_libero_package():
    code = ("import json; from harness.libero.setup import ensure_libero_config; ensure_libero_config();"
            "from libero.libero import benchmark; d = benchmark.get_benchmark_dict();"
            "print(json.dumps({k: d[k]().n_tasks for k in " + repr(list(registry.SUITES)) + "}))")
    out = subprocess.run([str(_libero_env()), "-c", code], capture_output=True, text=True, timeout=300,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {s.name: s.n_tasks for s in registry.SUITES.values()}


@pytest.mark.libero
def test_client_evaluates_a_served_tiny_policy_on_each_suite(tmp_path):
    python = _libero_env()
    problem = subprocess.run([str(python), "-c", "from harness.libero.setup import assets_problem as a; print(a() or '')"],
                             capture_output=True, text=True, timeout=120).stdout.strip()
    if problem:
        pytest.skip(problem)
    from eval_fixtures import save_tiny_policy

    from harness import results
    from harness.eval.policies import PolicyRunner
    from harness.eval.server import PolicyServer

    save_tiny_policy(tmp_path / "policy", overrides=["model.head.state_dim=8"], normalization=False)
    server = PolicyServer(PolicyRunner(tmp_path / "policy"), "127.0.0.1", 0)
    port = server.start_in_thread()
    try:
        out = subprocess.run([str(python), "-m", "harness.libero.client", "--url", f"ws://127.0.0.1:{port}",
                              "--out", str(tmp_path / "store"), "--checkpoint-id", "tiny", "--tasks", "0",
                              "--episodes", "2", "--image-size", "64", "--run-id", "eval-libero-test"],
                             capture_output=True, text=True, timeout=1800)
    finally:
        server.stop()
    assert out.returncode == 0, out.stderr[-3000:]
    rows = results.read_episodes(tmp_path / "store" / "eval-libero-test")
    assert sorted({r["suite"] for r in rows}) == sorted(registry.SUITES) and len(rows) == 8
    assert all(r["steps"] <= registry.SUITES[r["suite"]].max_steps for r in rows)
    assert results.read_eval(tmp_path / "store" / "eval-libero-test").complete
