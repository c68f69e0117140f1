"""The tabletop-mini suite on real robosuite: each task steps, seeds reproduce, generation
round-trips and resumes. Kept short for the default run; the 50-episode checks are `slow`."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from harness.data.collect import collect_demo
from harness.data.episode import Episode
from harness.data.generate import GenerateSpec, generate, staged_path
from harness.data.lerobot_read import LeRobotDataset
from harness.errors import ThawError
from harness.sim import TASKS, get_task
from harness.sim.env import TabletopEnv

pytest.importorskip("robosuite")


def test_unknown_task_lists_valid_ones():
    with pytest.raises(ThawError, match="valid tasks: lift, stack, can-to-bin"):
        get_task("lfit")


@pytest.mark.parametrize("task", list(TASKS))
def test_each_task_steps_with_two_views_and_seeded_resets(task):
    env = TabletopEnv(task, image_size=32)
    try:
        obs, _ = env.reset(seed=3)
        assert obs["instruction"] in TASKS[task].instructions
        assert obs["state"].shape == (9,) and obs["state"].dtype == np.float32
        assert set(obs["images"]) == {"agentview", "wrist"}
        for img in obs["images"].values():
            assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 1
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(np.zeros(7))
        assert not terminated and not truncated and reward == 0.0
        first = env.robosuite.sim.get_state().flatten().copy()
        # the same seed gives the same initial state, even after other episodes ran
        env.reset(seed=4)
        again, _ = env.reset(seed=3)
        np.testing.assert_array_equal(env.robosuite.sim.get_state().flatten()[1:], _initial(task, 3)[1:])
        assert not np.array_equal(first, env.robosuite.sim.get_state().flatten())  # 3 steps moved it
        np.testing.assert_array_equal(again["images"]["agentview"], env.reset(seed=3)[0]["images"]["agentview"])
    finally:
        env.close()



def test_steps_without_render_draw_nothing_and_leave_the_rendered_pixels_unchanged():
    """render=False skips the draw; the steps that do render get the pixels, and every step the
    state, that rendering at every step gives (the camera observables keep their sampling clock)."""
    env = TabletopEnv("lift", image_size=32)
    actions = np.random.default_rng(0).uniform(-1, 1, (9, 7))
    draws = []
    render = env.robosuite.sim.render
    env.robosuite.sim.render = lambda *a, **k: draws.append(k["camera_name"]) or render(*a, **k)
    try:
        def run(renders_at):
            seen = [env.reset(seed=5)[0]]
            seen += [env.step(a, render=renders_at(t))[0] for t, a in enumerate(actions, 1)]
            return seen

        every = run(lambda t: True)
        assert len(draws) == 2 * 10  # reset + 9 steps, two cameras each
        draws.clear()
        some = run(lambda t: t % 4 == 0)
        assert sorted(draws) == sorted(["agentview", "robot0_eye_in_hand"] * 3)  # reset, steps 4 and 8
        for t, (a, b) in enumerate(zip(every, some, strict=True)):
            np.testing.assert_array_equal(a["state"], b["state"])
            if t % 4:
                assert "images" not in b  # a skipped render leaves nothing to misread
            else:
                for view in ("agentview", "wrist"):
                    np.testing.assert_array_equal(a["images"][view], b["images"][view])
        assert not np.array_equal(every[4]["images"]["agentview"], every[8]["images"]["agentview"])
    finally:
        env.close()


def test_closing_one_env_leaves_another_envs_pixels_unchanged():
    """MuJoCo frees a render context in whichever GL context is current: an env closed while
    another's context is current (an evaluation moving its slots from one task to the next) must
    free its own, or the other env's textures are gone from its next frames."""
    keep, other = TabletopEnv("lift", image_size=32), TabletopEnv("stack", image_size=32)
    try:
        other.reset(seed=3)
        before = keep.reset(seed=3)[0]["images"]  # the kept env's context is current now
        other.close()
        after = keep.reset(seed=3)[0]["images"]
        for view in ("agentview", "wrist"):
            np.testing.assert_array_equal(before[view], after[view])
    finally:
        keep.close()


def test_envs_of_one_scene_share_a_render_context_and_build_and_draw_as_robosuite_alone(monkeypatch):
    """Two envs of one task in one process (an env worker's two slots) draw with one uploaded
    scene, and their robot-alone models are compiled only when read. Against robosuite's own build
    (its robot model compiled at once, a render context of its own): the same scene model and
    robot model, and, stepped in turn, each env gets the frames and states of an env alone, also
    once the other is closed or has outgrown the shared buffer."""
    import mujoco
    from robosuite.models.robots.robot_model import RobotModel

    from harness.sim import robot_models
    from harness.sim.render import SHARED_CONTEXTS

    actions = np.random.default_rng(0).uniform(-1, 1, (6, 7))

    def saved(model):
        buf = np.empty(mujoco.mj_sizeModel(model), np.uint8)
        mujoco.mj_saveModel(model, None, buf)
        return buf

    def assert_same(want, have, views=("agentview", "wrist")):
        for w, h in zip(want, have, strict=True):
            np.testing.assert_array_equal(w["state"], h["state"])
            for view in views:
                np.testing.assert_array_equal(w["images"][view], h["images"][view])

    def episode(env, seed):
        return [env.reset(seed=seed)[0]] + [env.step(a)[0] for a in actions]

    robot_models.compile_robot_models_on_read()  # what every env build does first; robosuite's own is kept
    with monkeypatch.context() as m:
        m.setattr(RobotModel, "set_mujoco_model", robot_models.ROBOSUITE_SET_MUJOCO_MODEL)
        alone = TabletopEnv("lift", image_size=32)
    robot = alone.robosuite.robots[0].robot_model
    assert isinstance(robot.__dict__["_thaw_mujoco_model"], mujoco.MjModel)  # compiled during the build
    models = saved(alone.robosuite.sim.model._model), saved(robot.mujoco_model)
    expected = {seed: episode(alone, seed) for seed in (1, 2)}
    alone.close()
    del robot
    a, b = TabletopEnv("lift", image_size=32), TabletopEnv("lift", image_size=32)
    try:
        assert isinstance(a.robosuite.robots[0].robot_model.__dict__["_thaw_mujoco_model"], str)  # not compiled
        np.testing.assert_array_equal(saved(a.robosuite.sim.model._model), models[0])
        np.testing.assert_array_equal(saved(a.robosuite.robots[0].robot_model.mujoco_model), models[1])
        ctx = {e: e.robosuite.sim._render_context_offscreen for e in (a, b)}
        assert ctx[a].con is ctx[b].con and ctx[a].gl_ctx is ctx[b].gl_ctx
        got = {a: [a.reset(seed=1)[0]], b: [b.reset(seed=2)[0]]}
        for act in actions:  # one step each in turn: every frame drawn right after the other env's
            for env in (a, b):
                got[env].append(env.step(act)[0])
        assert_same(expected[1], got[a])
        assert_same(expected[2], got[b])
        ctx[b].update_offscreen_size(800, 600)  # a bigger camera: b gets its own context, a keeps the shared one
        assert ctx[b].con is not ctx[a].con and (ctx[b].con.offWidth, ctx[b].con.offHeight) == (800, 600)
        a.close()
        assert_same(expected[1], episode(b, 1), views=("agentview",))
        ctx.clear()
    finally:
        a.close()
        b.close()
    assert not SHARED_CONTEXTS.held  # the last env of a scene frees its context


_FIRST_ENV_FREED = """
import gc, weakref
from harness.sim.env import TabletopEnv
from harness.sim.render import SHARED_CONTEXTS
env = TabletopEnv("lift", image_size=32)
env.reset(3)
sim = weakref.ref(env.robosuite.sim)
env.close()
del env
gc.collect()
print(sim() is None, len(SHARED_CONTEXTS.held))
"""


def test_the_first_env_of_a_process_is_freed_on_close():
    """The first render context of a process imports PyOpenGL, which keeps an ImportError (its
    optional accelerator) with a traceback through that import: closed, the first env, its sim and
    its scene's shared context must still be freed. A fresh process, since the import happens once."""
    out = subprocess.run([sys.executable, "-c", _FIRST_ENV_FREED], check=True, capture_output=True, text=True)
    assert out.stdout.split() == ["True", "0"]


_INITIAL: dict = {}


def _initial(task, seed):
    """Initial sim state from a fresh env with the same settings: what a reused env must match.
    (Camera settings are part of the env: with cameras off the cube starts ~1 mm lower.)"""
    if (task, seed) not in _INITIAL:
        env = TabletopEnv(task, image_size=32)
        env.reset(seed)
        _INITIAL[task, seed] = env.robosuite.sim.get_state().flatten().copy()
        env.close()
    return _INITIAL[task, seed]


def _assert_same_dataset(a: LeRobotDataset, b: LeRobotDataset):
    assert len(a) == len(b) and a.tasks == b.tasks
    for i in range(len(a)):
        ea, eb = a.episodes[i], b.episodes[i]
        assert ea.index == eb.index and ea.instructions == eb.instructions
        np.testing.assert_array_equal(ea.action, eb.action)
        np.testing.assert_array_equal(ea.state, eb.state)
        for key in a.cameras.values():
            np.testing.assert_array_equal(a.frames(i, key), b.frames(i, key))


@pytest.mark.slow  # 15-25 s: run by .ci/run's slow group, outside the default suite's budget
def test_generate_round_trip_and_resume(tmp_path):
    spec = GenerateSpec(tasks=("lift",), episodes_per_task=2, seed=7, camera_size=32)
    summary = generate(tmp_path / "ds", spec, workers=1, progress=False)
    assert summary["episodes"] == 2
    ds = LeRobotDataset(tmp_path / "ds")
    assert ds.version == "v3.0" and len(ds) == 2 and not (tmp_path / ".ds.staging").exists()

    # every frame, action and instruction equals an independent collection of the same demo
    env = TabletopEnv("lift", image_size=32)
    demo = collect_demo(env, spec.seed, 1, spec.noise)
    env.close()
    rec = ds.episodes[1]
    np.testing.assert_array_equal(rec.action, demo.action)
    np.testing.assert_array_equal(rec.state, demo.state)
    assert rec.instructions == [demo.instruction] * len(demo)
    for view in ("agentview", "wrist"):
        np.testing.assert_array_equal(ds.frames(1, ds.resolve_camera(view)), demo.images[view])

    # a killed run: episode 1 finished, episode 0 died mid-write (a stray temp file)
    staging = tmp_path / ".resumed.staging"
    demo.meta.update(index=1, attempt=0)
    demo.save(staged_path(staging, "lift", 1))
    (staging / "lift" / ".000000.npz.abc.tmp").write_bytes(b"half an episode")
    summary = generate(tmp_path / "resumed", spec, workers=1, progress=False)
    assert summary["episodes"] == 1  # only the missing one was collected
    _assert_same_dataset(LeRobotDataset(tmp_path / "resumed"), ds)
    # re-running a finished dataset does nothing; other settings are refused
    assert generate(tmp_path / "ds", spec, progress=False)["already_complete"]
    with pytest.raises(ThawError, match="other settings"):
        generate(tmp_path / "ds", GenerateSpec(("lift",), 3, seed=7, camera_size=32), progress=False)


def test_play_corpus_keeps_failed_and_capped_rollouts_at_each_noise_level(tmp_path):
    from harness.data.collect import PLAY_NOISE, collect_play

    spec = GenerateSpec(tasks=("lift",), episodes_per_task=3, seed=5, camera_size=32, kind="play", max_steps=25)
    generate(tmp_path / "play", spec, workers=1, progress=False)
    ds = LeRobotDataset(tmp_path / "play")
    assert len(ds) == 3
    # lift's expert needs more than 25 steps: every play episode is kept although none succeeded
    assert [len(ep.action) for ep in ds.episodes] == [25, 25, 25]
    env = TabletopEnv("lift", image_size=32, max_steps=25)
    for i, noise in enumerate(PLAY_NOISE):
        ep = collect_play(env, spec.seed, i)
        assert ep.meta["noise"] == noise and ep.meta["success"] is False
        np.testing.assert_array_equal(ds.episodes[i].action, ep.action)
    env.close()
    assert GenerateSpec(("lift",), 2).as_json().keys().isdisjoint({"kind", "max_steps"})  # older manifests still match
    with pytest.raises(ThawError, match="unknown dataset kind 'noisy'; choose one of demos, play"):
        GenerateSpec(("lift",), 2, kind="noisy")


@pytest.mark.sim
def test_killed_generate_subprocess_resumes_to_the_same_dataset(tmp_path):
    args = [sys.executable, "-m", "harness.cli", "data", "generate", "--tasks", "lift", "--episodes", "4",
            "--seed", "1", "data.camera_size=32"]
    subprocess.run([*args, "--out", str(tmp_path / "clean")], check=True, capture_output=True)
    proc = subprocess.Popen([*args, "--out", str(tmp_path / "killed")], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    staged = tmp_path / ".killed.staging" / "lift"
    deadline = time.time() + 300
    while time.time() < deadline and len(list(staged.glob("*.npz"))) < 2:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "killed").exists() and 2 <= len(list(staged.glob("*.npz"))) < 4
    for p in staged.glob("*.npz"):
        Episode.load(p)  # every staged file is whole
    subprocess.run([*args, "--out", str(tmp_path / "killed")], check=True, capture_output=True)
    _assert_same_dataset(LeRobotDataset(tmp_path / "killed"), LeRobotDataset(tmp_path / "clean"))


def test_robosuite_import_notices_are_quiet_and_its_other_warnings_are_not():
    """A fresh process that builds an env prints none of robosuite's import notices; an error
    robosuite logs later still reaches stderr (env builds keep only its errors)."""
    code = ("from harness.sim.env import TabletopEnv; TabletopEnv('lift').close();"
            "from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER as log; log.error('a real problem')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "macro file" not in out.stderr and "robosuite_models" not in out.stderr
    assert "a real problem" in out.stderr


def _files(root):
    # a writer's lock (an empty hidden sibling) is no artefact: a refused command may leave one
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")
            if p.is_file() and not p.name.endswith(".lock")} | {str(p.relative_to(root)) + "/": 0 for p in root.rglob("*")
                                                                     if p.is_dir()}


def test_a_damaged_staged_demo_is_one_line_and_a_rerun_records_it_again(tmp_path, monkeypatch, capsys):
    """A staged .npz cut short or with one byte changed: packing it is refused in one line naming it
    (the tree untouched), and the same command run again records that demonstration anew."""
    import harness.data.generate as gen
    from harness.cli import main
    from harness.config import load_config

    argv = ["data", "generate", "--out", str(tmp_path / "ds"), "--tasks", "lift", "--episodes", "1", "--seed", "7",
            "data.camera_size=32"]
    spec = GenerateSpec.from_config(load_config("tiny", overrides=["data.camera_size=32"]), tasks=["lift"],
                                    episodes=1, seed=7)
    env = TabletopEnv("lift", image_size=32)
    demo = collect_demo(env, spec.seed, 0, spec.noise)
    env.close()
    staged = staged_path(tmp_path / ".ds.staging", "lift", 0)
    demo.save(staged)
    (staged.parent.parent / gen.MANIFEST).write_text(json.dumps(spec.as_json()))  # as a killed run leaves it
    whole = staged.read_bytes()
    # what the start's check would catch, damaged after it (while the run collects the others)
    monkeypatch.setattr(gen, "_drop_damaged", lambda staging, spec: None)
    for damaged in (whole[: len(whole) // 2], whole[:len(whole) // 2] + bytes([whole[len(whole) // 2] ^ 1])
                    + whole[len(whole) // 2 + 1:]):
        staged.write_bytes(damaged)
        before = _files(tmp_path)
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and re.search(r"staged demonstration '.*000000\.npz' is damaged.*re-run", err[0]), err
        assert _files(tmp_path) == before and not (tmp_path / "ds").exists()
    monkeypatch.undo()
    assert main(argv) == 0
    assert "000000.npz' is damaged" in capsys.readouterr().err  # said, then recorded again
    ds = LeRobotDataset(tmp_path / "ds")
    np.testing.assert_array_equal(ds.episodes[0].action, demo.action)
    assert not (tmp_path / ".ds.staging").exists()
