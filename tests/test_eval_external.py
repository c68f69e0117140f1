"""LIBERO and RoboCasa-GR1 through `thaw eval` / EvalJob: the checkpoint is served here and the
benchmark's client runs in its own environment. Argument building and refusals always run; the
protocol over a real LIBERO is marked `libero`."""

import dataclasses
import json
import os
import sys
from pathlib import Path

import pytest
from eval_fixtures import save_tiny_policy
from helpers import benchmark_python

from harness.config import load_config
from harness.errors import ThawError
from harness.eval.external import client_command, selection_args
from harness.eval.runner import evaluate


def _cfg(preset, **eval_fields):
    cfg = load_config(preset, overrides=["align.weight=0"])
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, **eval_fields))


def test_eval_tasks_become_the_clients_selection():
    assert selection_args(_cfg("libero-tiny")) == []
    assert selection_args(_cfg("libero-tiny", tasks=("libero_goal", "libero_10"))) == [
        "--suites", "libero_goal,libero_10"]
    assert selection_args(_cfg("libero-tiny", tasks=("libero_goal/7", "libero_10/0"))) == [
        "--suites", "libero_goal,libero_10", "--tasks", "libero_goal/7,libero_10/0"]
    with pytest.raises(ThawError, match="did you mean 'libero_goal'"):
        selection_args(_cfg("libero-tiny", tasks=("libero_gaol",)))
    with pytest.raises(ThawError, match="either whole suites or suite/task entries"):
        selection_args(_cfg("libero-tiny", tasks=("libero_goal", "libero_10/0")))
    assert selection_args(_cfg("robocasa-gr1-tiny", tasks=("PnPCupToDrawerClose",))) == [
        "--tasks", "PnPCupToDrawerClose"]


def test_client_command_carries_the_protocol_entry_and_typed_tags(tmp_path):
    cfg = _cfg("robocasa-gr1-tiny", episodes_per_task=3, max_steps=50, replan_every=8)
    cmd = client_command(cfg, Path("/env/bin/python"), "ws://127.0.0.1:1", "ck", 1, "rtx5090", tmp_path, "eval-x",
                         {"eval_seed": 1, "cell": "a/b"})
    assert cmd[:3] == ["/env/bin/python", "-m", "harness.robocasa.client"]
    args = dict(zip(cmd[3::2], cmd[4::2], strict=False))
    assert (args["--seed"], args["--slot"], args["--episodes"], args["--replan"]) == ("1", "rtx5090", "3", "8")
    assert args["--max-steps"] == "50" and args["--run-id"] == "eval-x"
    assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--tag"] == ['eval_seed=1', 'cell="a/b"']
    with pytest.raises(ThawError, match="eval.max_steps does not apply to libero"):
        client_command(_cfg("libero-tiny", max_steps=5), Path("p"), "u", "c", 0, "s", tmp_path, "r", {})


def test_tags_read_back_as_json_values():
    from harness.eval.benchmark_client import _tag

    assert _tag("eval_seed=1") == ("eval_seed", 1) and _tag('cell="a/b"') == ("cell", "a/b")
    assert _tag("cell=a/b") == ("cell", "a/b")


def test_missing_environment_and_wrong_interface_are_one_line_each(tmp_path):
    save_tiny_policy(tmp_path / "libero", preset="libero-tiny")
    save_tiny_policy(tmp_path / "tiny")
    cfg = _cfg("libero-tiny", client_python=str(tmp_path / "no-env" / "bin" / "python"))
    with pytest.raises(ThawError, match=r"no libero environment at .*no-env.*`thaw env libero`.*eval.client_python"):
        evaluate(cfg, str(tmp_path / "libero"), 0, "local-a", tmp_path / "out")
    with pytest.raises(ThawError, match="9-dim state but libero uses 8-dim"):
        evaluate(cfg, str(tmp_path / "tiny"), 0, "local-a", tmp_path / "out")
    with pytest.raises(ThawError, match="eval.perturbation applies to the in-process benchmarks only"):
        evaluate(_cfg("libero-tiny", perturbation="camera"), str(tmp_path / "libero"), 0, "local-a", tmp_path / "out")
    with pytest.raises(ThawError, match=r"eval.shard must be in \[0, eval.shards\)"):
        evaluate(_cfg("libero-tiny", shards=2, shard=2), str(tmp_path / "libero"), 0, "local-a", tmp_path / "out")
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_client_shards_are_disjoint_pieces_of_the_jobs_slice(tmp_path):
    from harness.eval.episodes import shard_items
    from harness.eval.external import client_pieces

    items = list(range(23))
    for shard, shards, workers in ((0, 1, 0), (0, 1, 3), (1, 2, 2), (2, 3, 4)):
        pieces = client_pieces(_cfg("libero-tiny", shard=shard, shards=shards, workers=workers), tmp_path, "eval-x")
        got = [i for _, _, (k, big_k) in pieces for i in shard_items(items, k, big_k)]
        assert sorted(got) == shard_items(items, shard, shards) and len(set(got)) == len(got)
    (root, run_id, _), = client_pieces(_cfg("libero-tiny", workers=1), tmp_path, "eval-x")
    assert (root, run_id) == (tmp_path, "eval-x")  # one client writes the run folder itself
    assert [r for _, r, _ in client_pieces(_cfg("libero-tiny", workers=2), tmp_path, "eval-x")] == [
        "eval-x-shard0of2", "eval-x-shard1of2"]


@pytest.fixture
def standin_libero(monkeypatch, tmp_path):
    """`thaw eval`'s LIBERO path with tests/standin_client.py as the client: a real server, real
    client processes and the real shard/merge code; only LIBERO's simulator is left out."""
    import os
    import sys

    from harness.benchmarks import records as benchmarks

    tests = str(Path(__file__).parent)
    monkeypatch.setitem(benchmarks.RECORDS, "libero", dataclasses.replace(benchmarks.RECORDS["libero"],
                                                                          client="standin_client"))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]))
    save_tiny_policy(tmp_path / "policy", preset="libero-tiny")
    cfg = _cfg("libero-tiny", tasks=("libero_spatial/0", "libero_spatial/1", "libero_goal/3"), episodes_per_task=3,
               client_python=sys.executable)
    return cfg, str(tmp_path / "policy")


def test_sharded_clients_cover_every_episode_once_and_a_killed_shard_resumes(standin_libero, tmp_path, monkeypatch,
                                                                             capfd):
    from eval_fixtures import strip_time

    from harness import results
    from harness.eval.shards import merge_shards

    cfg, policy = standin_libero
    # one request per forward: the server's answers are then bit-identical whichever shard asks (batched
    # forwards round differently; the batched case is checked at the end)
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, max_batch=1))
    whole = evaluate(cfg, policy, 0, "local-a", tmp_path / "one")  # one client, the sequential order
    expected = results.read_episodes(tmp_path / "one" / whole)
    assert [(r["task"], r["episode"]) for r in expected][:4] == [
        ("pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate", e) for e in (0, 1, 2)] + [
        ("pick_up_the_black_bowl_next_to_the_ramekin_and_place_it_on_the_plate", 0)]
    capfd.readouterr()

    # two clients against one server; each SIGKILLs itself after 2 episodes (the first to die stops the other)
    two = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, workers=2))
    monkeypatch.setenv("THAW_STANDIN_DIE_AFTER", "2")
    with pytest.raises(ThawError, match=r"libero client \d of 2 failed \(exit -9\)"):
        evaluate(two, policy, 0, "local-a", tmp_path / "two")
    clients = tmp_path / "two" / whole / "clients"
    before = {p.name: results.read_episodes(p) for p in clients.iterdir() if p.is_dir()}
    assert sorted(before) == [f"{whole}-shard0of2", f"{whole}-shard1of2"]
    assert not (tmp_path / "two" / whole / results.EVAL_FILE).exists()  # nothing merged from unfinished pieces
    killed = [rows for rows in before.values() if len(rows) == 2]
    assert killed  # at least the shard that killed itself kept its 2 finished episodes
    monkeypatch.delenv("THAW_STANDIN_DIE_AFTER")
    capfd.readouterr()
    assert evaluate(two, policy, 0, "local-a", tmp_path / "two") == whole  # same id as the unsharded run
    rerun = capfd.readouterr().out
    merged = results.read_episodes(tmp_path / "two" / whole)
    # every (task, episode) once, in the sequential order, with the sequential run's outcomes
    assert strip_time(merged) == strip_time(expected)
    kept = [row for rows in before.values() for row in rows]
    assert all(row in merged for row in kept)  # wall_s and all: the finished episodes were not run again
    assert rerun.count(" episode ") == len(expected) - len(kept)
    assert results.read_eval(tmp_path / "two" / whole).complete and not clients.exists()
    assert json.loads((tmp_path / "two" / whole / "eval_spec.json").read_text()) == json.loads(
        (tmp_path / "one" / whole / "eval_spec.json").read_text())
    # done is done: a third call finds the complete record and starts nothing
    stamp = (tmp_path / "two" / whole / results.EVAL_FILE).stat().st_mtime_ns
    assert evaluate(two, policy, 0, "local-a", tmp_path / "two") == whole
    assert (tmp_path / "two" / whole / results.EVAL_FILE).stat().st_mtime_ns == stamp

    # a SLURM-array-style split: 2 job shards, each on 2 clients, merged by `thaw eval --merge`'s function
    ids = [evaluate(dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, shards=2, shard=i, workers=2)),
                    policy, 0, "local-a", tmp_path / "array") for i in range(2)]
    assert ids == [f"{whole}-shard0of2", f"{whole}-shard1of2"]
    assert merge_shards(tmp_path / "array", ids) == whole
    assert strip_time(results.read_episodes(tmp_path / "array" / whole)) == strip_time(expected)

    # the server batching the two clients' requests (the default): the same episodes and outcomes
    batched = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, workers=2, max_batch=16, max_wait_ms=50.0))
    run = evaluate(batched, policy, 0, "local-a", tmp_path / "batched")
    outcome = ("task", "suite", "episode", "seed", "success", "steps", "queries")
    assert [{k: r[k] for k in outcome} for r in results.read_episodes(tmp_path / "batched" / run)] == [
        {k: r[k] for k in outcome} for r in expected]


def test_client_records_carry_the_serving_process_fingerprint(standin_libero, tmp_path, monkeypatch):
    """The 2-seed x 2-slot protocol through EvalJobs and a client in another process: each record names
    the hardware that computed the actions (the server's fingerprint) beside the client's own fields, so
    the analysis tells one machine's slots (one replicate per seed) from two GPU models (four)."""
    import torch

    from analysis.load import load_results
    from harness import results
    from harness.config import config_to_dict
    from harness.eval import EvalJob, protocol_runs
    from harness.eval import server as server_module

    cfg, policy = standin_libero
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, tasks=("libero_spatial/0",), episodes_per_task=1,
                                                            seeds=(0, 1), device_slots=("a100", "rtx5090")))
    entries = protocol_runs(cfg)
    ids = [EvalJob(config_to_dict(cfg), policy, s, d, str(tmp_path / "one"))() for s, d in entries]
    devices = [results.read_eval(tmp_path / "one" / i).device for i in ids]
    assert devices[0]["client"] == "standin_client" and devices[0]["torch"] == torch.__version__
    assert devices[0]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert devices[0]["torch_device"] == "cpu" and devices[0]["gpu"] is None and devices[0]["renderer"]
    one = load_results(tmp_path / "one")
    assert len(one.evals) == 2 and "4 eval runs on identical hardware" in one.notes[0]

    # the same jobs served from two GPU models (the cluster's slots), told apart only by the server
    real = server_module.device_fingerprint
    for (seed, slot) in entries:
        gpu = {"a100": "NVIDIA A100-SXM4-80GB", "rtx5090": "NVIDIA GeForce RTX 5090"}[slot]
        monkeypatch.setattr(server_module, "device_fingerprint", lambda device, gpu=gpu: {**real(device), "gpu": gpu})
        EvalJob(config_to_dict(cfg), policy, seed, slot, str(tmp_path / "two"))()
    two = load_results(tmp_path / "two")
    assert len(two.evals) == 4 and not two.notes
    assert set(two.evals["device.gpu"]) == {"NVIDIA A100-SXM4-80GB", "NVIDIA GeForce RTX 5090"}


@pytest.mark.libero
def test_libero_runs_the_two_seed_two_slot_protocol_through_eval_jobs(tmp_path):
    """Four EvalJobs on one LIBERO task, each one served episode: four complete records that the
    analysis summarises as mean +- std over n=4, like any benchmark's protocol."""
    from analysis.aggregate import run_scores, summarize
    from analysis.load import load_results
    from harness import results
    from harness.config import config_to_dict
    from harness.eval import EvalJob, protocol_runs

    python = benchmark_python("libero")
    save_tiny_policy(tmp_path / "policy", preset="libero-tiny")
    cfg = _cfg("libero-tiny", tasks=("libero_spatial/0",), episodes_per_task=1, seeds=(0, 1),
               device_slots=("a100", "rtx5090"), client_python=str(python))
    entries = protocol_runs(cfg)
    run_ids = [EvalJob(config_to_dict(cfg), str(tmp_path / "policy"), seed, slot, str(tmp_path / "store"),
                       tags={"trial": 3})() for seed, slot in entries]
    assert len(set(run_ids)) == 4
    for run_id, (seed, slot) in zip(run_ids, entries, strict=True):
        record = results.read_eval(tmp_path / "store" / run_id)
        assert record.complete and (record.eval_seed, record.device_slot) == (seed, slot)
        assert results.read_run(tmp_path / "store" / run_id).tags["trial"] == 3  # typed through the client, not "3"
    # both slots on this one machine replay the same episodes: one replicate per seed (two GPU models
    # would keep four, test_client_records_carry_the_serving_process_fingerprint)
    res = load_results(tmp_path / "store")
    spatial = summarize(run_scores(res.episodes, res.runs)["libero_spatial"])
    assert spatial.n == 2 and spatial.std is not None  # one suite: the LIBERO average itself stays NaN
    assert "4 eval runs on identical hardware" in res.notes[0]
    raw = load_results(tmp_path / "store", collapse=False)
    assert summarize(run_scores(raw.episodes, raw.runs)["libero_spatial"]).n == 4
    # a second call finds each record complete and returns at once, with the same ids
    assert [EvalJob(config_to_dict(cfg), str(tmp_path / "policy"), s, d, str(tmp_path / "store"))()
            for s, d in entries] == run_ids


def test_clients_that_outnumber_the_cores_run_nicer_than_the_server(tmp_path):
    """Two clients beside the serving process on one core: each runs at the workers' niceness
    above this process's (as env workers do, harness.sim.cpu_share.worker_niceness)."""
    from harness.eval.external import run_clients
    from harness.sim import cpu_share

    base = os.nice(0)
    # each client waits for the niceness to be set (it is, right after it starts) and writes it down
    probe = ("import os, sys, time\n"
             "for _ in range(200):\n"
             "    if os.nice(0) != int(sys.argv[2]):\n"
             "        break\n"
             "    time.sleep(0.025)\n"
             "open(sys.argv[1], 'w').write(str(os.nice(0)))\n")
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, cores[:1])  # the clients inherit it
    try:
        run_clients([[sys.executable, "-c", probe, str(tmp_path / f"c{j}"), str(base)] for j in range(2)], "libero")
    finally:
        os.sched_setaffinity(0, cores)
    assert [int((tmp_path / f"c{j}").read_text()) for j in range(2)] == [base + cpu_share.WORKER_NICENESS] * 2
