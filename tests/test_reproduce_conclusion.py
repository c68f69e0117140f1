"""The reproduction report's plain statements follow the evidence: a resolved gain is called one,
the control comparison is stated, floor tasks are named, and the CI width is checked against its target."""

import random
import re

import pytest
from results_fixtures import write_eval_run

from analysis.load import load_results
from analysis.report import Group, comparison
from reproduce.conclusion import conclusions

GROUPS = {"baseline": Group("baseline", ("align.weight=0",)),
          "distilled-wm": Group("distilled-wm", ("align.teacher=thaw-wm",)),
          "distilled-control": Group("distilled-control", ("align.teacher=thaw-control",))}


def _store(root, counts: dict[str, list[int]], per_task=40):
    rng = random.Random(0)
    for variant, (weight, teacher) in {"baseline": (0.0, None), "distilled-wm": (0.5, "thaw-wm"),
                                       "distilled-control": (0.5, "thaw-control")}.items():
        for train_seed in (0, 1):
            cfg = {"align": {"weight": weight, "teacher": teacher}, "train": {"seed": train_seed}}
            for seed in (0, 1):
                write_eval_run(root, f"eval-{variant}-{train_seed}-{seed}", cfg, {"study": "reproduce"},
                               "tabletop-mini", seed, "local-a", {"tabletop-mini": counts[variant]}, per_task,
                               f"ckpt-{variant}-{train_seed}", rng=rng)
    return load_results(root)


def test_a_clear_gain_over_both_references_is_called_resolved(tmp_path):
    res = _store(tmp_path, {"baseline": [8, 0, 0], "distilled-wm": [36, 0, 0], "distilled-control": [9, 0, 0]})
    lines = conclusions(res, GROUPS, "a lot.", target=8.0)
    text = "\n".join(lines)
    assert "distilled-wm − baseline: +23.3 points" in text  # (36 - 8) / 40 / 3 tasks
    assert "resolved: aligning to the world model raised success" in text
    assert "resolved: the world model beats the control teacher" in text
    # two of three tasks never succeed: named, since they carry no information about the difference
    assert "On 2 of 3 task(s) all three policies had the same outcome" in text
    assert "tabletop-mini_task1 (no episode succeeded), tabletop-mini_task2 (no episode succeeded)" in text
    assert "matched episodes" in text and "at most 8 points; this run's is" in text
    assert lines[-1] == "What the miniature lacks relative to the paper: a lot."


def test_no_difference_is_said_plainly_with_what_it_rules_out(tmp_path):
    res = _store(tmp_path, {"baseline": [20, 10, 5], "distilled-wm": [21, 9, 5], "distilled-control": [20, 10, 6]})
    text = "\n".join(conclusions(res, GROUPS, "x", target=8.0))
    assert text.count("not resolved: the interval includes 0") == 2
    assert "it rules out a gain above" in text and "same outcome" not in text
    half = float(re.search(r"\(half-width (\d+\.\d)", text).group(1))
    assert f"this run's is {half:.1f} ({'met' if half <= 8 else 'not met'})" in text


def test_the_headline_interval_is_over_training_seeds_with_the_checkpoints_one_beside_it(tmp_path):
    res = _store(tmp_path, {"baseline": [20, 10, 5], "distilled-wm": [24, 9, 5], "distilled-control": [20, 10, 6]})
    first = conclusions(res, GROUPS, "x", target=8.0)[0]
    assert "95% method CI [" in first and "2 training seeds resampled" in first
    assert "these checkpoints: 95% paired CI [" in first
    method = re.search(r"method CI \[([-+.\d]+), ([-+.\d]+)\]", first).groups()
    ck = re.search(r"these checkpoints: 95% paired CI \[([-+.\d]+), ([-+.\d]+)\]", first).groups()
    # the method interval adds the training seeds' variation: never narrower than the episode-only one
    assert float(method[1]) - float(method[0]) >= float(ck[1]) - float(ck[0])
    # the episodes' power is said to be about episodes only, and the seeds' spread says what 8 points takes
    text = "\n".join(conclusions(res, GROUPS, "x", target=8.0))
    assert "(episodes only: the spread between training seeds is not in it)" in text
    seeds = re.search(r"Training seeds: the 2 seeds' paired differences \(distilled-wm − baseline: ([-+.\d]+), "
                      r"([-+.\d]+)\) have an sd of ([.\d]+) points, .* each seed's episodes \(sd ([.\d]+) points\) "
                      r"on top; .* a half-width of 8 points takes about (\d+) training seeds per arm", text)
    assert seeds, text
    from analysis.stats import seeds_for_half_width

    main = comparison(res, GROUPS["baseline"], GROUPS["distilled-wm"])
    assert float(seeds.group(4)) == pytest.approx(main["episode_var"] ** 0.5, abs=0.05) and main["episode_var"] > 0
    assert int(seeds.group(5)) == seeds_for_half_width(main["seed_diffs"], 8.0, main["episode_var"])


def test_a_width_is_not_met_when_tasks_at_the_floor_make_it_narrow(tmp_path):
    # every arm at 0% on two of three tasks: the averaged interval is narrow because of them
    res = _store(tmp_path, {"baseline": [20, 0, 0], "distilled-wm": [21, 0, 0], "distilled-control": [20, 0, 0]})
    text = "\n".join(conclusions(res, GROUPS, "x", target=50.0))
    assert "(met)" not in text
    assert "not met as sized: 2 of 3 task(s) had every arm at the same outcome" in text
    assert "over the 1 task(s) that varied it is about" in text
    # every task varying: the same target is met
    res = _store(tmp_path / "all", {"baseline": [20, 10, 5], "distilled-wm": [21, 9, 5],
                                    "distilled-control": [20, 10, 6]})
    assert "(met)" in "\n".join(conclusions(res, GROUPS, "x", target=50.0))
