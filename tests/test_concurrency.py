"""Writers of the results store under concurrency: every trial row lands, one writer per run id,
one builder per cache or dataset folder. Real processes (fork), the real CLI and writers."""

import multiprocessing as mp
import os
import signal
import time

import pytest
import torch

from harness import results
from harness.cli import main
from harness.errors import ThawError
from harness.eval import records
from harness.locks import claim, lock_path

FORK = mp.get_context("fork")


def _trials_add(root, i, start):
    while time.time() < start:  # line every writer up on the same instant
        time.sleep(0.001)
    code = main(["trials", "add", "--results", str(root), "--policy", "thaw", "--task", f"task{i % 2}",
                 "--platform", "franka", "1", "0", "1"])
    os._exit(code)


def test_64_concurrent_trials_add_keep_every_row(tmp_path):
    start = time.time() + 1.0
    procs = [FORK.Process(target=_trials_add, args=(tmp_path, i, start)) for i in range(64)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0] * 64
    from analysis.trials import read_trials

    rows = read_trials(tmp_path)  # the file's seal checked: every writer's rows under one digest
    assert len(rows) == 64 * 3
    for task in ("task0", "task1"):  # numbered 0..95 per cell, each index once
        assert sorted(r["trial"] for r in rows if r["task"] == task) == list(range(96))
    assert sum(r["success"] for r in rows) == 64 * 2


def _eval_record(run_id, writer):
    run = results.RunRecord(run_id, "eval", config={"writer": writer}, tags={"writer": writer})
    rec = results.EvalRecord(run_id, "ckpt-0", "tabletop-mini", 0, "local-a", {"node": writer}, complete=False)
    return run, rec


def _hold_run(out, run_id, ready, release):
    run, rec = _eval_record(run_id, "first")
    records.open_run(out, run, rec, {"tasks": ["lift"]})
    records.append(out, run_id, {"suite": "tabletop-mini", "task": "lift", "episode": 0, "success": True,
                                 "steps": 10, "seed": 0, "return": 1.0, "wall_s": 0.1})
    ready.set()
    release.wait(30)
    os._exit(0)


def test_a_second_writer_of_one_run_id_is_refused_and_the_run_stays_one_writers(tmp_path):
    run_id = "eval-ckpt-0-s0-local-a-abcd1234"
    ready, release = FORK.Event(), FORK.Event()
    holder = FORK.Process(target=_hold_run, args=(tmp_path, run_id, ready, release))
    holder.start()
    assert ready.wait(30)
    run, rec = _eval_record(run_id, "second")
    with pytest.raises(ThawError, match="is being written by another process") as err:
        records.open_run(tmp_path, run, rec, {"tasks": ["lift"]})
    assert "\n" not in str(err.value)
    folder = tmp_path / run_id
    assert results.read_run(folder).tags == {"writer": "first"}
    assert results.read_eval(folder).device == {"node": "first"}
    release.set()
    holder.join(30)
    # the holder is gone (its lock went with it): the run can be reopened and resumes its episode
    assert records.open_run(tmp_path, run, rec, {"tasks": ["lift"]}) == {("lift", 0)}
    assert results.read_eval(folder).device == {"node": "second"}


def _hold_claim(folder, ready):
    with claim(folder, "test"):
        ready.set()
        time.sleep(60)


def _synthetic_cache_inputs():
    from harness.teachers.synthetic import moving_square_episodes, samples
    from harness.teachers.world_model import FrameModel, WorldModelConfig, WorldModelTeacher, save_world_model

    return samples(moving_square_episodes(episodes=4, length=10)), FrameModel, WorldModelConfig, \
        WorldModelTeacher, save_world_model


def test_two_builders_of_one_cache_one_is_refused_and_no_stray_state(tmp_path):
    from harness.cache import FeatureCache
    from harness.teachers.extract import build_cache

    data, FrameModel, WorldModelConfig, WorldModelTeacher, save_world_model = _synthetic_cache_inputs()
    torch.manual_seed(0)
    teacher = WorldModelTeacher.from_pretrained(
        save_world_model(FrameModel(WorldModelConfig(horizon=2, action_steps=2)), tmp_path / "wm"))
    kw = dict(dataset="synthetic", dataset_version="1", batch_size=8, chunk_size=16, progress=False)
    out = tmp_path / "cache"
    ready = FORK.Event()
    holder = FORK.Process(target=_hold_claim, args=(out, ready))  # a builder mid-build
    holder.start()
    assert ready.wait(30)
    with pytest.raises(ThawError, match="cache build .* is being written by another process"):
        build_cache(out, teacher, data, ("agentview", "wrist"), **kw)
    assert not out.exists()  # the refused builder wrote nothing
    os.kill(holder.pid, signal.SIGKILL)  # a killed builder releases its claim with its process
    holder.join(30)
    build_cache(out, teacher, data, ("agentview", "wrist"), **kw)
    assert sorted(p.name for p in out.iterdir()) == ["features.bin", "index.npy", "meta.json"]
    FeatureCache.open(out)
    assert lock_path(out).parent == out.parent  # the lock never lives inside the cache


def test_two_generators_of_one_dataset_one_is_refused(tmp_path):
    from harness.data.generate import GenerateSpec, generate

    out = tmp_path / "ds"
    ready = FORK.Event()
    holder = FORK.Process(target=_hold_claim, args=(out, ready))
    holder.start()
    assert ready.wait(30)
    try:
        with pytest.raises(ThawError, match="dataset generation .* is being written by another process"):
            generate(out, GenerateSpec(("lift",), 1, seed=0, camera_size=32), progress=False)
        assert not out.exists() and not any(p.name.startswith(".ds.") and p.is_dir() for p in tmp_path.iterdir())
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.join(30)


def test_claims_are_reentrant_in_one_process(tmp_path):
    with claim(tmp_path / "x", "test"), claim(tmp_path / "x", "test"):
        pass
    with claim(tmp_path / "x", "test"):  # released after the outer block
        pass

