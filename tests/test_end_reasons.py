"""Why each episode ended: the rollout records it, the store checks it, old records still read,
and errors are counted apart from failures (or as failures when asked) in every output."""

import numpy as np
import pytest
from results_fixtures import config, write_eval_run

from analysis.load import load_results
from analysis.report import Group, recipe_report
from analysis.variance_report import compare_report, variance_report
from harness import results as store
from harness.eval.rollout import episode_steps


class LineEnv:
    """A one-dimensional task: succeed by stepping +1 `goal` times; `crash_at` raises in step."""

    action_dim = 1

    def __init__(self, goal=3, limit=5, crash_at=None):
        self.goal, self.limit, self.crash_at = goal, limit, crash_at

    def reset(self, seed):
        self.x, self.t = 0, 0
        return {"images": {}}, {}

    def step(self, action, render=True):
        self.t += 1
        if self.crash_at == self.t:
            raise RuntimeError("physics blew up")
        self.x += int(action[0] > 0)
        done = self.x >= self.goal
        return {"images": {}}, float(done), done, self.t >= self.limit, {"success": done}


def _run(env, action):
    gen = episode_steps(env, 0, replan_every=1)
    next(gen)  # the reset's observation
    try:
        while True:
            gen.send(np.array([[action]]))
    except StopIteration as stop:
        return stop.value[0]


def test_rollout_records_why_each_episode_ended():
    assert _run(LineEnv(), 1.0)["end_reason"] == "success"
    assert _run(LineEnv(), -1.0)["end_reason"] == "step_limit"
    row = _run(LineEnv(), float("nan"))
    assert (row["end_reason"], row["success"], row["steps"]) == ("nonfinite_action", False, 0)
    row = _run(LineEnv(crash_at=2), 1.0)
    assert row["end_reason"] == "env_error" and "physics blew up" in row["end_detail"] and row["steps"] == 1
    for r in (row, _run(LineEnv(), 1.0)):
        store.check_episode(r | {"task": "t", "suite": "s", "episode": 0, "seed": 0}, "here")


def test_store_refuses_unknown_or_contradictory_reasons():
    row = {"task": "t", "suite": "s", "episode": 0, "seed": 0, "success": False, "steps": 3, "return": None,
           "wall_s": 1.0}
    assert store.check_episode(dict(row), "x") and store.end_reason(row) == "step_limit"  # an old record
    with pytest.raises(store.ResultsError, match="end_reason 'crashed' is not one of"):
        store.check_episode({**row, "end_reason": "crashed"}, "x")
    with pytest.raises(store.ResultsError, match="contradicts success=False"):
        store.check_episode({**row, "end_reason": "success"}, "x")


def _store_with_errors(root, errors: int):
    """Two checkpoints on the same 2 x 20 scenes; the first `errors` episodes of B's first task
    ended in an environment error, the rest as the counts say."""
    for ck, counts in (("a", [10, 10]), ("b", [12, 10])):
        for seed in (0, 1):
            run_id = f"eval-{ck}-s{seed}"
            write_eval_run(root, run_id, {**config(weight=0.5 if ck == "b" else 0.0), "train": {"seed": 0}}, {"study": "main"},
                           "tabletop-mini", seed, "a100", {"tabletop-mini": counts}, 20, f"ckpt-{ck}")
            if ck == "b" and errors:
                rows = store.read_episodes(root / run_id)
                for r in rows:
                    r["end_reason"] = "success" if r["success"] else "step_limit"
                for r in rows[:errors]:
                    r.update(success=False, end_reason="env_error", end_detail="RuntimeError: physics")
                store.write_eval(root, store.read_eval(root / run_id), rows)


def test_errors_are_counted_apart_and_never_silently_equal(tmp_path):
    _store_with_errors(tmp_path / "clean", 0)
    _store_with_errors(tmp_path / "err", 4)
    clean, err = load_results(tmp_path / "clean"), load_results(tmp_path / "err")
    assert clean.errors.empty and not clean.notes and set(clean.episodes["end_reason"]) == {"success", "step_limit"}
    assert len(err.errors) == 8 and len(err.episodes) == len(clean.episodes) - 8
    assert "8 of 160 episodes in 2 runs ended in an error (env_error 8)" in err.notes[0]
    assert "over the 152 episodes that reached an outcome" in err.notes[0]
    v = variance_report(err, "ckpt-b")
    assert "errors: 8 episodes ended in an error (env_error 8)" in v and v.startswith("note: 8 of 160")
    c = compare_report(err, "ckpt-a", "ckpt-b")
    assert "72 matched episodes" in c and "note: 8 of 160" in c  # the errors' pairs are dropped, and said so
    groups = [Group("a", ("align.weight=0",)), Group("b", ("align.weight=0.5",))]
    md = recipe_report(err, groups, "t").markdown(tmp_path)
    assert "| errors |" in md and "| 8 |" in md and "Errors: 8 of 160 episodes" in md
    fail = load_results(tmp_path / "err", errors_as_failures=True)
    assert len(fail.episodes) == 160 and len(fail.errors) == 8 and "count as failures" in fail.notes[0]
    assert (~fail.episodes[fail.episodes["end_reason"] == "env_error"]["success"]).all()


def test_tables_and_variance_cli_say_how_many_errors(tmp_path, capsys):
    from harness.cli import main

    _store_with_errors(tmp_path, 4)
    assert main(["tables", "--results", str(tmp_path), "--out", str(tmp_path / "t"), "--format", "md",
                 "--table", "I"]) == 0
    out = capsys.readouterr().out
    assert "8 errors" in out and "ended in an error (env_error 8)" in out
    assert main(["variance", "--results", str(tmp_path), "--checkpoint", "ckpt-b", "--errors-as-failures"]) == 0
    assert "count as failures" in capsys.readouterr().out


def _failing_on(calls_to_fail, monkeypatch):
    """PolicyRunner.infer raising on the given call numbers (1-based): a policy failing mid-run."""
    from harness.eval.policies import PolicyRunner

    real, calls = PolicyRunner.infer, []

    def infer(self, requests):
        calls.append(len(requests))
        if len(calls) in calls_to_fail:
            raise RuntimeError(f"CUDA error on call {len(calls)}")
        return real(self, requests)

    monkeypatch.setattr(PolicyRunner, "infer", infer)
    return calls


def test_a_failed_policy_call_ends_its_episode_as_a_policy_error_and_the_run_goes_on(policy_dir, tmp_path,
                                                                                    monkeypatch):
    from eval_fixtures import eval_cfg, strip_time

    from harness.eval import evaluate

    cfg = eval_cfg(tasks=("lift",), episodes_per_task=3, max_steps=6, replan_every=4)  # 2 calls an episode
    clean_id = evaluate(cfg, policy_dir, 0, "local", tmp_path / "clean")
    clean = store.read_episodes(tmp_path / "clean" / clean_id)
    _failing_on({2}, monkeypatch)  # episode 0's second call
    run_id = evaluate(cfg, policy_dir, 0, "local", tmp_path / "err")
    assert store.read_eval(tmp_path / "err" / run_id).complete
    rows = store.read_episodes(tmp_path / "err" / run_id)
    assert [r["end_reason"] for r in rows] == ["policy_error"] + [r["end_reason"] for r in clean[1:]]
    assert rows[0]["steps"] == 4 and not rows[0]["success"] and "CUDA error on call 2" in rows[0]["end_detail"]
    assert strip_time(rows[1:]) == strip_time(clean[1:])  # the next episodes are the clean run's
    res = load_results(tmp_path / "err")
    assert len(res.errors) == 1 and "(policy_error 1)" in res.notes[0]


def test_a_policy_that_keeps_failing_stops_the_run_with_its_episodes_kept(policy_dir, tmp_path, monkeypatch):
    from eval_fixtures import eval_cfg

    from harness.eval import evaluate
    from harness.eval.failures import LIMIT

    cfg = eval_cfg(tasks=("lift",), episodes_per_task=6, max_steps=6, replan_every=4)
    _failing_on(set(range(3, 100)), monkeypatch)  # episode 0 runs, then every call fails
    with pytest.raises(RuntimeError, match=f"CUDA error on call {2 + LIMIT}"):
        evaluate(cfg, policy_dir, 0, "local", tmp_path)
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert not store.read_eval(folder).complete  # a re-run resumes it
    rows = store.read_episodes(folder)
    assert [r["end_reason"] for r in rows][1:] == ["policy_error"] * (LIMIT - 1)


def test_env_workers_end_a_failed_batchs_episodes_as_policy_errors_and_go_on(policy_dir):
    from harness.eval.executor import EpisodeSpec
    from harness.eval.policies import PolicyRunner
    from harness.eval.workers import EnvWorkerPool

    runner = PolicyRunner(policy_dir, "cpu")
    spec = EpisodeSpec(kind="model", benchmark="tabletop-mini", eval_seed=0, replan_every=2, max_steps=4,
                       perturbation="none", image_size=runner.image_size, views=runner.views,
                       chunk=runner.chunk, action_dim=runner.action_dim)
    calls, failed, rows = [], [], {}

    def infer(requests):
        calls.append(len(requests))
        if len(calls) == 2:
            failed.append(len(requests))
            raise ValueError("server-side hiccup")
        return runner.infer(requests)

    pool = EnvWorkerPool(spec, 2, [["lift", "lift"]] * 2, slots=2)
    try:
        pool.run([("lift", e) for e in range(6)], infer, lambda item, row, frames: rows.update({item: row}),
                 max_batch=4)
    finally:
        pool.close()
    assert len(rows) == 6
    errors = [r for r in rows.values() if r["end_reason"] == "policy_error"]
    assert len(errors) == failed[0] and all("server-side hiccup" in r["end_detail"] for r in errors)
    assert all(r["end_reason"] in store.OUTCOME_REASONS for r in rows.values() if r not in errors)
