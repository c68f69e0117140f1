"""`thaw eval --compare A B` end to end on real robosuite rollouts: two tiny random-weight policies
(and the scripted expert against the random actor) on matched episodes, in rounds, stopping for
each of its reasons; the record says why and when; a killed comparison resumes; bad input is one line."""

import json
from pathlib import Path

import pytest
from eval_fixtures import save_tiny_policy

from analysis.load import load_results
from harness import results
from harness.cli import main
from harness.eval import compare as compare_module

FAST = ["eval.tasks=[lift]", "eval.max_steps=4", "eval.replan_every=4"]  # one policy call an episode


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    root = tmp_path_factory.mktemp("policies")
    for name, seed in (("a", 0), ("b", 1)):
        save_tiny_policy(root / name, seed=seed)
    return str(root / "a"), str(root / "b")


def _record(out) -> dict:
    (path,) = Path(out).glob("sequential-*.json")
    return json.loads(path.read_text())


def _arm_rows(out, record, arm):
    folder = Path(out) / record["arms"][arm]["run_id"]
    assert results.read_eval(folder).complete  # the store reads a stopped arm as a finished record
    return results.read_episodes(folder)


@pytest.mark.slow  # 15-25 s: run by .ci/run's slow group, outside the default suite's budget
def test_two_tiny_policies_stop_at_the_cap_on_matched_episodes_and_a_killed_comparison_resumes(
        policies, tmp_path, capsys, monkeypatch):
    a, b = policies
    assert main(["eval", "--compare", a, b, *FAST, "--max-episodes", "6", "--round", "2", "--seed", "0", "--slot",
                 "local-a", "--out", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    rec = _record(tmp_path)
    assert rec["stopped"]["reason"] == "cap" and rec["stopped"]["round"] == 3 and rec["stopped"]["pairs"] == 6
    assert [r["pairs"] for r in rec["rounds"]] == [2, 4, 6] and "stopped at round 3 (the cap" in out
    assert rec["method"].startswith("hedged betting confidence sequence")
    rows_a, rows_b = _arm_rows(tmp_path, rec, "A"), _arm_rows(tmp_path, rec, "B")
    # matched: the same task, episode index, scene seed and policy noise seed; other policies, other actions
    assert [(r["task"], r["episode"], r["seed"], r["policy_seed"]) for r in rows_a] == [
        (r["task"], r["episode"], r["seed"], r["policy_seed"]) for r in rows_b]
    assert [r["episode"] for r in rows_a] == list(range(6))
    assert all(x["actions_sha"] != y["actions_sha"] for x, y in zip(rows_a, rows_b, strict=True))
    # the sequence is the one its pairs give, round by round
    diffs = [int(y["success"]) - int(x["success"]) for x, y in zip(rows_a, rows_b, strict=True)]
    cs = compare_module.BettingCS(0.05)
    for r, k in zip(rec["rounds"], (0, 2, 4), strict=True):
        seq = cs.update(diffs[k:k + 2])
        assert (r["low"], r["high"]) == (round(seq.low, 4), round(seq.high, 4))
    # a finished comparison runs nothing again
    stamp = [p.stat().st_mtime_ns for p in sorted(tmp_path.rglob("*.json*"))]
    assert main(["eval", "--compare", a, b, *FAST, "--max-episodes", "6", "--round", "2", "--out",
                 str(tmp_path), "--quiet"]) == 0
    assert "stopped at round 3" in capsys.readouterr().out
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.rglob("*.json*"))] == stamp
    # every analysis output names the sequential method and where it stopped
    res = load_results(tmp_path)
    assert len(res.runs) == 2 and any("evaluated sequentially" in n and "round 3 (cap)" in n for n in res.notes)
    assert main(["variance", "--results", str(tmp_path), "--compare", res.runs["checkpoint_id"].iloc[0],
                 res.runs["checkpoint_id"].iloc[1]]) == 0
    assert "hedged betting confidence sequence" in capsys.readouterr().out

    # killed after round 2, then run again: the rounds evaluated are read back, only round 3 runs
    from harness.config import load_config
    from harness.eval import runner  # compare imports evaluate from it at each call
    from harness.eval.compare import Design, compare

    def die_after_round_2(line):
        if line.startswith("round 2"):
            raise KeyboardInterrupt

    cfg, design = load_config("tiny", overrides=["align.weight=0", *FAST]), Design(max_episodes=6, round_episodes=2)
    with pytest.raises(KeyboardInterrupt):
        compare(cfg, a, b, 0, "local-a", tmp_path / "cut", design, say=die_after_round_2)
    assert not list((tmp_path / "cut").glob("sequential-*.json"))
    calls, original = [], runner.evaluate
    monkeypatch.setattr(runner, "evaluate", lambda *args, **kw: calls.append(kw["upto"]) or original(*args, **kw))
    resumed = compare(cfg, a, b, 0, "local-a", tmp_path / "cut", design, say=lambda line: None)
    assert calls == [6, 6]  # round 3, once per arm
    assert resumed["rounds"] == rec["rounds"] and resumed["stopped"] == rec["stopped"]


def test_a_narrow_sequence_stops_before_the_cap(policies, tmp_path):
    a, b = policies
    # two policies that both fail every 4-step lift: all differences 0, the sequence narrows around 0
    assert main(["eval", "--compare", a, b, *FAST, "--max-episodes", "10", "--round", "2", "--width", "140",
                 "--out", str(tmp_path), "--quiet"]) == 0
    rec = _record(tmp_path)
    assert rec["stopped"]["reason"] == "narrow" and rec["stopped"]["round"] == 3
    assert rec["stopped"]["high"] - rec["stopped"]["low"] <= 140 < rec["rounds"][1]["high"] - rec["rounds"][1]["low"]
    assert len(_arm_rows(tmp_path, rec, "A")) == 6  # the 4 episodes per arm under the cap were never run


@pytest.mark.slow
def test_a_real_difference_excludes_zero_early(tmp_path):
    assert main(["eval", "--compare", "scripted:random", "scripted:expert", "eval.tasks=[lift]", "eval.max_steps=70", "--max-episodes",
                 "40", "--round", "10", "--out", str(tmp_path), "--quiet"]) == 0
    rec = _record(tmp_path)
    assert rec["stopped"]["reason"] == "excludes 0" and rec["stopped"]["low"] > 0 and rec["stopped"]["pairs"] < 40


@pytest.mark.parametrize("argv, message", [
    (["--compare", "scripted:random", "scripted:expert", "--width", "0"], r"--width is in points and must be > 0"),
    (["scripted:random", "--width", "10"], r"--width applies to a sequential comparison"),
    (["--compare", "scripted:random", "scripted:expert", "--protocol"], r"drop --protocol"),
    (["--compare", "scripted:random", "scripted:expert", "eval.tasks=[lift,stack]", "--max-episodes", "1"],
     r"fewer than one episode for each of the 2 tasks"),
    (["--compare", "scripted:random", "scripted:expert", "--preset", "libero-tiny"], r"through its own client"),
    ([], r"needs a CHECKPOINT \(or --compare A B"),
])
def test_bad_compare_input_is_one_line(argv, message, tmp_path, capsys):
    import re

    assert main(["eval", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
