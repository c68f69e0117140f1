"""Evaluation on real robosuite rollouts: determinism, resume, protocol, shards, workers, bad input.

Episodes are kept short (a few steps) so the default run stays fast; the long checks (expert
>= 95% over many episodes) are marked slow.
"""

import collections
import gc
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from eval_fixtures import eval_cfg, save_tiny_policy, strip_time

from harness import results
from harness.config import config_to_dict, load_config
from harness.errors import ThawError
from harness.eval import EvalJob, evaluate, protocol_runs
from harness.eval.episodes import episode_list, shard_items
from harness.eval.failures import LIMIT
from harness.eval.shards import merge_shards
from harness.sim import cpu_share

ROOT = Path(__file__).resolve().parents[1]


def _episodes(out, run_id):
    return results.read_episodes(Path(out) / run_id)


def test_protocol_runs_cross_seeds_and_slots():
    cfg = load_config("tiny", overrides=["eval.device_slots=[local-a,local-b]"])  # tiny itself runs one slot
    assert protocol_runs(cfg) == [(0, "local-a"), (0, "local-b"), (1, "local-a"), (1, "local-b")]
    with pytest.raises(ThawError, match="repeated"):
        protocol_runs(eval_cfg(seeds=(0, 0)))


def test_shard_slices_partition_the_episode_list():
    items = episode_list(["lift", "stack"], 5)
    parts = [shard_items(items, i, 4) for i in range(4)]
    assert sorted(sum(parts, [])) == sorted(items) and len(set(sum(parts, []))) == len(items)
    with pytest.raises(ThawError, match="shard"):
        shard_items(items, 4, 4)


def test_same_checkpoint_seed_device_gives_identical_episodes(policy_dir, tmp_path):
    cfg = eval_cfg(tasks=("lift",), episodes_per_task=2, max_steps=6, replan_every=4)
    a = evaluate(cfg, policy_dir, 0, "local-a", tmp_path / "a")
    b = evaluate(cfg, policy_dir, 0, "local-a", tmp_path / "b")
    assert a == b  # the run id is a function of what is evaluated
    rows_a, rows_b = _episodes(tmp_path / "a", a), _episodes(tmp_path / "b", b)
    assert len(rows_a) == 2 and strip_time(rows_a) == strip_time(rows_b)
    assert all(r["steps"] == 6 and r["queries"] == 2 for r in rows_a)  # 6 steps, a new chunk every 4
    assert rows_a[0]["actions_sha"] != rows_a[1]["actions_sha"]
    # another eval seed samples other flow noise: other actions from the same initial states
    c = evaluate(cfg, policy_dir, 1, "local-a", tmp_path / "c")
    rows_c = _episodes(tmp_path / "c", c)
    assert [r["seed"] for r in rows_c] == [r["seed"] for r in rows_a]
    assert [r["actions_sha"] for r in rows_c] != [r["actions_sha"] for r in rows_a]
    rec = results.read_eval(tmp_path / "a" / a)
    assert rec.complete and rec.eval_seed == 0 and rec.device_slot == "local-a"
    for key in ("gpu", "driver", "cuda", "torch", "cpu", "mujoco_gl", "renderer", "node"):
        assert key in rec.device
    assert rec.device["mujoco_gl"] and "unavailable" not in rec.device["renderer"]
    run = results.read_run(tmp_path / "a" / a)
    assert run.kind == "eval" and run.checkpoint["id"] == rec.checkpoint_id


def test_killed_evaluation_resumes_without_duplicates(policy_dir, tmp_path):
    cfg = eval_cfg(tasks=("lift",), episodes_per_task=4, max_steps=8)
    ref = evaluate(cfg, policy_dir, 0, "local-a", tmp_path / "ref")
    job = EvalJob(config_to_dict(cfg), policy_dir, 0, "local-a", str(tmp_path / "run"))
    code = ("import pickle, sys; job = pickle.loads(bytes.fromhex(sys.argv[1])); job()")
    import pickle

    proc = subprocess.Popen([sys.executable, "-c", code, pickle.dumps(job).hex()], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    episodes = tmp_path / "run" / ref / "episodes.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (episodes.is_file() and episodes.read_text().count("\n") >= 1):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = episodes.read_text().count("\n")
    assert 1 <= done_before < 4, "the kill should land mid-evaluation"
    assert not results.read_eval(tmp_path / "run" / ref).complete
    with open(episodes, "a") as f:  # and the process died in the middle of writing a line
        f.write('{"task": "lift", "epis')
    assert job() == ref
    lines = episodes.read_text().splitlines()
    assert len(lines) == 4 and len({json.loads(x)["episode"] for x in lines}) == 4
    assert strip_time(_episodes(tmp_path / "run", ref)) == strip_time(_episodes(tmp_path / "ref", ref))
    before = episodes.stat().st_mtime_ns
    assert job() == ref and episodes.stat().st_mtime_ns == before  # complete: nothing is redone


def test_protocol_expands_to_four_tagged_records(tmp_path):
    cfg = eval_cfg(tasks=("lift",), episodes_per_task=1, max_steps=5, device_slots=("local-a", "local-b"))
    ids = [EvalJob(config_to_dict(cfg), "scripted:random", seed, slot, str(tmp_path), tags={"study": "main"})()
           for seed, slot in protocol_runs(cfg)]
    assert len(set(ids)) == 4
    got = set()
    for run_id in ids:
        rec, run = results.read_eval(tmp_path / run_id), results.read_run(tmp_path / run_id)
        assert rec.complete and run.tags["study"] == "main"
        assert "eval_seed" not in run.tags  # the record's own field, stored once
        got.add((rec.eval_seed, rec.device_slot))
    assert got == {(0, "local-a"), (0, "local-b"), (1, "local-a"), (1, "local-b")}


def test_four_shards_merged_equal_one_unsharded_run(tmp_path):
    cfg = eval_cfg(tasks=("lift", "stack"), episodes_per_task=3, max_steps=10)
    whole = evaluate(cfg, "scripted:random", 0, "local-a", tmp_path / "whole")
    ids = [evaluate(eval_cfg(cfg, shards=4, shard=i), "scripted:random", 0, "local-a", tmp_path / "sharded")
           for i in range(4)]
    assert len(set(ids)) == 4
    with pytest.raises(ThawError, match="shard3of4"):  # a missing shard is named, to be re-run alone
        merge_shards(tmp_path / "sharded", ids[:3])
    merged = merge_shards(tmp_path / "sharded", ids)
    assert merged == whole
    assert strip_time(_episodes(tmp_path / "sharded", merged)) == strip_time(_episodes(tmp_path / "whole", whole))
    assert results.read_eval(tmp_path / "sharded" / merged).complete


def test_random_policy_scores_about_zero(tmp_path):
    cfg = eval_cfg(tasks=("lift",), episodes_per_task=4)
    rows = _episodes(tmp_path, evaluate(cfg, "scripted:random", 0, "local-a", tmp_path))
    assert sum(r["success"] for r in rows) == 0 and all(r["steps"] == 120 for r in rows)
    assert gc.get_freeze_count() == 0  # what the run kept out of the collector's walks is walked again


def test_expert_through_the_same_path_succeeds(tmp_path):
    cfg = eval_cfg(tasks=("lift",), episodes_per_task=2)
    rows = _episodes(tmp_path, evaluate(cfg, "scripted:expert", 0, "local-a", tmp_path))
    assert all(r["success"] for r in rows) and all(r["steps"] < 120 for r in rows)


@pytest.mark.slow
def test_expert_scores_at_least_95_percent_and_random_zero(tmp_path):
    cfg = eval_cfg(episodes_per_task=20, workers=2)
    rows = _episodes(tmp_path, evaluate(cfg, "scripted:expert", 0, "local-a", tmp_path))
    assert len(rows) == 60 and sum(r["success"] for r in rows) / 60 >= 0.95
    rows = _episodes(tmp_path, evaluate(eval_cfg(episodes_per_task=5, workers=2), "scripted:random", 0, "local-a",
                                        tmp_path))
    assert sum(r["success"] for r in rows) == 0


@pytest.mark.slow  # 15-25 s: run by .ci/run's slow group, outside the default suite's budget
def test_workers_and_batching_give_the_in_process_episodes(policy_dir, tmp_path):
    cfg = eval_cfg(tasks=("lift", "stack"), episodes_per_task=2, max_steps=6)
    one = evaluate(cfg, policy_dir, 0, "local-a", tmp_path / "one")
    ref = strip_time(_episodes(tmp_path / "one", one))
    # unbatched workers, one or several episodes in flight in each: bit-identical actions (the
    # worker path and the interleaving of a worker's episodes change nothing)
    for workers, slots in ((2, 1), (2, 2), (1, 3)):
        out = tmp_path / f"w{workers}-s{slots}"
        stats = {}
        run = evaluate(eval_cfg(cfg, workers=workers, max_batch=1, env_slots=slots), policy_dir, 0, "local-a", out,
                       stats=stats)
        assert strip_time(_episodes(out, run)) == ref, (workers, slots)
        # a worker that started late may find every item taken (four 6-step episodes): no span of its own
        assert 1 <= len(stats["worker_busy_s"]) <= workers and min(stats["worker_busy_s"]) > 0
    # batched: two workers' requests answered in one forward. Batched matmuls round differently
    # from single ones (float, not batch-invariant), so only the outcomes are compared here.
    stats = {}
    three = evaluate(eval_cfg(cfg, workers=2, max_batch=2, max_wait_ms=1500.0), policy_dir, 0, "local-a",
                     tmp_path / "three", stats=stats)
    assert max(stats["batch_sizes"]) == 2
    # each worker built the env of its first task on start and said when
    assert len(stats["worker_ready_s"]) == 2
    outcome = [(r["task"], r["episode"], r["success"], r["steps"]) for r in ref]
    assert [(r["task"], r["episode"], r["success"], r["steps"]) for r in _episodes(tmp_path / "three", three)] == outcome


def test_each_workers_slots_warm_up_on_the_task_they_are_first_handed():
    from harness.eval.executor import EpisodeSpec
    from harness.eval.workers import warm_tasks

    spec = EpisodeSpec(kind="random", benchmark="tabletop-mini", eval_seed=0, replan_every=4, max_steps=None,
                       perturbation="none", image_size=64, views=("agentview",), chunk=8, action_dim=7)
    items = episode_list(["lift", "stack", "can-to-bin"], 4)
    # the slots spread over the tasks, every worker's first slot first (each holds its own env), the
    # most steps left first (can-to-bin 360 per episode, stack 240, lift 120): the run does not end
    # on a long episode begun last
    assert warm_tasks(spec, items, 2, 1) == [["can-to-bin"], ["stack"]]
    assert warm_tasks(spec, items, 2, 2) == [["can-to-bin", "lift"], ["stack", "can-to-bin"]]
    assert warm_tasks(spec, items[:1], 1, 2) == [["lift", None]]


def test_workers_keep_to_their_tasks_and_build_about_one_env_per_task(tmp_path):
    """Three tasks on two workers: each worker runs its own task's episodes while any is left, so
    the run builds at most four envs (a shared queue in task order has both workers build all
    three: six), and the episodes are those of the in-process run."""
    cfg = eval_cfg(tasks=("lift", "stack", "can-to-bin"), episodes_per_task=4, max_steps=4)
    stats = {}
    one = evaluate(cfg, "scripted:random", 0, "local-a", tmp_path / "one", stats=stats)
    assert stats["env_builds"] == 3
    stats = {}
    two = evaluate(eval_cfg(cfg, workers=2), "scripted:random", 0, "local-a", tmp_path / "two", stats=stats)
    assert stats["env_builds"] <= 4, stats
    assert strip_time(_episodes(tmp_path / "two", two)) == strip_time(_episodes(tmp_path / "one", one))


@pytest.mark.slow
def test_workers_without_a_spare_core_gather_their_requests_into_batches(policy_dir, tmp_path):
    """Two workers on at most two cores, two episodes in flight each: the batcher waits for more
    requests until one worker has both its episodes waiting, so batches hold two or more; and a
    worker whose episodes run out says so, so the last batches do not wait for requests that can
    never come (five episodes: one worker ends with a single episode in flight)."""
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, cores[:2])  # the workers spawned here inherit it
    try:
        # its own replan interval: 12 steps, a request every 4, three per episode
        cfg = eval_cfg(tasks=("lift",), episodes_per_task=5, max_steps=12, replan_every=4)
        stats = {}
        run = evaluate(eval_cfg(cfg, workers=2, env_slots=2), policy_dir, 0, "local-a", tmp_path / "gathered",
                       stats=stats)
    finally:
        os.sched_setaffinity(0, cores)
    sizes = stats["batch_sizes"]
    assert sum(sizes) == 5 * 3 and stats["batch_timeouts"] == 0, stats  # 12 steps, a request every 4
    assert sum(sizes) / len(sizes) >= 1.5, sizes
    # where the workers' time went: every request counted once with its round trip, every forward timed
    spent = stats["worker_spent"]
    assert sum(w["requests"] for w in spent) == 5 * 3 and all(w["env_s"] > 0 for w in spent), spent
    assert all(w["round_trip_s"] > 0 and w["wait_s"] >= 0 for w in spent if w["requests"]), spent
    assert {b: c for b, (c, _) in stats["forward_wall"].items()} == collections.Counter(sizes), stats["forward_wall"]
    # and with fewer cores than processes the workers yield to the policy's process
    assert stats["worker_niceness"] == [os.nice(0) + cpu_share.WORKER_NICENESS] * 2, stats["worker_niceness"]
    one = evaluate(cfg, policy_dir, 0, "local-a", tmp_path / "one")
    outcome = [(r["task"], r["episode"], r["success"], r["steps"]) for r in _episodes(tmp_path / "one", one)]
    assert [(r["task"], r["episode"], r["success"], r["steps"]) for r in _episodes(tmp_path / "gathered", run)] == outcome


def test_a_failing_policy_ends_every_worker_with_its_reason(policy_dir):
    """The policy raising in the middle of a run, and on every call after: the failed batches'
    episodes end as policy errors until LIMIT calls in a row failed; then every waiting episode is
    answered with the failure, each worker (two episodes in flight) ends instead of waiting
    forever, and the error reaches the caller."""
    from harness.eval.executor import EpisodeSpec
    from harness.eval.policies import PolicyRunner
    from harness.eval.workers import EnvWorkerPool

    runner = PolicyRunner(policy_dir, "cpu")
    spec = EpisodeSpec(kind="model", benchmark="tabletop-mini", eval_seed=0, replan_every=2, max_steps=8,
                       perturbation="none", image_size=runner.image_size, views=runner.views,
                       chunk=runner.chunk, action_dim=runner.action_dim)
    calls = []

    def infer(requests):
        calls.append(len(requests))
        if len(calls) > 3:
            raise ValueError("weights went NaN")
        return runner.infer(requests)

    pool = EnvWorkerPool(spec, 2, [["lift", "lift"]] * 2, slots=2)
    try:
        rows = []
        with pytest.raises(ValueError, match="weights went NaN"):
            pool.run([("lift", e) for e in range(8)], infer, lambda item, row, frames: rows.append(row), max_batch=4)
        assert len(calls) == 3 + LIMIT  # three answered, then LIMIT failed in a row
        assert any(r["end_reason"] == "policy_error" for r in rows)
        for p in pool.procs:  # each worker was told, and exits on its own
            p.join(timeout=30)
        assert [p.exitcode for p in pool.procs] == [0, 0]
    finally:
        pool.close()


def test_a_worker_killed_mid_run_is_reported_not_waited_for(policy_dir):
    """A worker killed while its episodes wait for answers (its pipe ends, the batch it was in is
    answered to no one) stops the run with its exit code, while the other worker is still stepping."""
    from harness.eval.executor import EpisodeSpec
    from harness.eval.policies import PolicyRunner
    from harness.eval.workers import EnvWorkerPool

    runner = PolicyRunner(policy_dir, "cpu")
    spec = EpisodeSpec(kind="model", benchmark="tabletop-mini", eval_seed=0, replan_every=2, max_steps=40,
                       perturbation="none", image_size=runner.image_size, views=runner.views,
                       chunk=runner.chunk, action_dim=runner.action_dim)
    pool = EnvWorkerPool(spec, 2, [["lift", "lift"]] * 2, slots=2)
    calls = []

    def infer(requests):
        calls.append(len(requests))
        if len(calls) == 3:
            os.kill(pool.procs[0].pid, signal.SIGKILL)
            pool.procs[0].join(timeout=30)
        return runner.infer(requests)

    try:
        start = time.monotonic()
        with pytest.raises(ThawError, match=r"env worker 0 died \(exit code -9\)"):
            pool.run([("lift", e) for e in range(8)], infer, lambda *a: None, max_batch=4)
        assert time.monotonic() - start < 60
    finally:
        pool.close()


@pytest.mark.slow
def test_rendering_only_observed_steps_gives_the_policy_the_every_step_images(policy_dir):
    """The policy receives bit-identical images whether every step renders or only the observed
    ones, so a seeded evaluation's actions, successes and step counts are unchanged."""
    import numpy as np

    from harness.eval.executor import EpisodeExecutor, EpisodeSpec
    from harness.eval.policies import PolicyRunner

    runner = PolicyRunner(policy_dir, "cpu")

    def run(render_every_step):
        spec = EpisodeSpec(kind="model", benchmark="tabletop-mini", eval_seed=0, replan_every=3, max_steps=10,
                           perturbation="none", image_size=runner.image_size, views=runner.views,
                           chunk=runner.chunk, action_dim=runner.action_dim, render_every_step=render_every_step)
        executor, seen = EpisodeExecutor(spec), []

        def ask(request):
            seen.append(request["images"])
            return runner.infer([request])[0]

        try:
            rows = [executor.run("lift", e, ask)[0] for e in range(2)]
        finally:
            executor.close()
        return strip_time(rows), seen

    rows_every, seen_every = run(True)
    rows_observed, seen_observed = run(False)
    assert rows_observed == rows_every and all(r["steps"] == 10 and r["queries"] == 4 for r in rows_every)
    assert len(seen_observed) == len(seen_every) == 8
    for a, b in zip(seen_every, seen_observed, strict=True):
        for view in runner.views:
            np.testing.assert_array_equal(a[view], b[view])


def test_bad_inputs_are_refused_with_one_clear_line(tmp_path):
    folder = tmp_path / "six"
    save_tiny_policy(folder, ["model.head.action_dim=6"])
    cfg = eval_cfg(tasks=("lift",), episodes_per_task=1, max_steps=2)
    with pytest.raises(ThawError, match=r"6-dim actions .* 7-dim"):
        evaluate(cfg, str(folder), 0, "local-a", tmp_path / "out")
    with pytest.raises(ThawError, match="valid tasks: lift, stack, can-to-bin"):
        evaluate(eval_cfg(tasks=("lfit",)), "scripted:random", 0, "local-a", tmp_path / "out")
    from dataclasses import replace

    with pytest.raises(ThawError, match="valid: tabletop-mini, gr1-tabletop .in-process., libero, robocasa-gr1"):
        evaluate(replace(cfg, data=replace(cfg.data, benchmark="liberro")), "scripted:random", 0, "a", tmp_path)
    with pytest.raises(ThawError, match="libero evaluates trained checkpoints through its client"):
        evaluate(replace(cfg, data=replace(cfg.data, benchmark="libero")), "scripted:random", 0, "a", tmp_path)
    with pytest.raises(ThawError, match="valid: none, camera, lighting, distractor"):
        evaluate(eval_cfg(cfg, perturbation="fog"), "scripted:random", 0, "local-a", tmp_path / "out")
    with pytest.raises(ThawError, match="does not exist"):
        evaluate(cfg, str(tmp_path / "nope"), 0, "local-a", tmp_path / "out")
    bare = tmp_path / "bare"
    save_tiny_policy(bare, normalization=False)
    with pytest.raises(ThawError, match="normalization.json"):
        evaluate(cfg, str(bare), 0, "local-a", tmp_path / "out")


def test_cli_eval_prints_a_summary_and_bad_input_is_one_line(tmp_path, capsys):
    from harness.cli import main

    assert main(["eval", "scripted:expert", "eval.tasks=[lift]", "eval.episodes_per_task=1", "--out",
                 str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "success 100.0% over 1 episodes (lift 100%)" in out
    assert main(["eval", "scripted:random", "eval.tasks=[lfit]", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did you mean 'lift'" in err[0] and "valid tasks: lift, stack, can-to-bin" in err[0]


def test_fingerprint_names_the_slurm_node_the_job_ran_on(monkeypatch):
    from harness.eval.fingerprint import device_fingerprint

    monkeypatch.setenv("SLURMD_NODENAME", "node-rtx5090")
    monkeypatch.setenv("SLURM_JOB_ID", "42")
    fp = device_fingerprint("cpu")
    assert fp["node"] == "node-rtx5090" and fp["slurm_job"] == "42" and fp["host"]
    monkeypatch.delenv("SLURMD_NODENAME")
    assert device_fingerprint("cpu")["node"] == fp["host"]


def test_fingerprint_names_the_kernels_torch_dispatches_to():
    import torch

    from harness.eval.fingerprint import device_fingerprint

    assert device_fingerprint("cpu")["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    # lowered by the environment on the same CPU: the fingerprint follows what torch runs, not the CPU's name
    code = "from harness.eval.fingerprint import device_fingerprint; print(device_fingerprint('cpu')['cpu_capability'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "ATEN_CPU_CAPABILITY": "default"})
    assert out.stdout.strip() == "DEFAULT"
