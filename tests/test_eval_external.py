"""LIBERO and RoboCasa-GR1 through `thaw eval` / EvalJob: the checkpoint is served here and the
benchmark's client runs in its own environment. Argument building and refusals always run; the
protocol over a real LIBERO is marked `libero`."""

import dataclasses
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
    from harness.eval.bench_client import _tag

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
    with pytest.raises(ThawError, match="eval.perturbation, eval.shards and eval.workers"):
        evaluate(_cfg("libero-tiny", perturbation="camera"), str(tmp_path / "libero"), 0, "local-a", tmp_path / "out")
    assert not (tmp_path / "out").exists()  # refused before anything was written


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
    res = load_results(tmp_path / "store")
    spatial = summarize(run_scores(res.episodes, res.runs)["libero_spatial"])
    assert spatial.n == 4 and spatial.std is not None  # one suite: the LIBERO average itself stays NaN
    # a second call finds each record complete and returns at once, with the same ids
    assert [EvalJob(config_to_dict(cfg), str(tmp_path / "policy"), s, d, str(tmp_path / "store"))()
            for s, d in entries] == run_ids
