"""The duration `thaw reproduce` announces comes from unit costs measured on the machine, not a constant."""

import dataclasses

import pytest

from harness.config import load_config
from reproduce.estimate import UnitCosts, stage_seconds

TASKS, SUITE = ("lift", "stack", "can-to-bin"), ("lift", "stack", "can-to-bin")


def _costs(scale=1.0, cores=2):
    return UnitCosts(physics_step=0.005 * scale, render=0.05 * scale, reset=0.08 * scale, env_build=2.0 * scale,
                     student_step=0.04 * scale, student_chunk=0.02 * scale, teacher_step=0.03 * scale, cores=cores)


def test_the_estimate_scales_with_the_measured_costs():
    cfg = load_config("tiny")
    one = stage_seconds(cfg, _costs(1.0), TASKS, SUITE, parallel=2)
    three = stage_seconds(cfg, _costs(3.0), TASKS, SUITE, parallel=2)
    assert set(one) == {"demos", "corpus", "teachers", "sweep", "perturbed", "analysis"}
    for stage, seconds in one.items():
        assert three[stage] == pytest.approx(3 * seconds), stage  # nothing in it but measured costs
    assert one["perturbed"] == 0.0 and one["sweep"] > one["teachers"] > 0  # tiny has no perturbed stage
    # a machine with one core runs the sweep's two jobs one after the other
    single = stage_seconds(cfg, _costs(1.0, cores=1), TASKS, SUITE, parallel=2)
    assert single["sweep"] == pytest.approx(2 * one["sweep"])


def test_the_estimate_follows_the_presets_sizes():
    cfg = load_config("tiny")
    base = stage_seconds(cfg, _costs(), TASKS, SUITE, parallel=2)
    more = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=2 * cfg.train.steps),
                               reproduce=dataclasses.replace(cfg.reproduce, teacher_steps=2 * cfg.reproduce.teacher_steps))
    doubled = stage_seconds(more, _costs(), TASKS, SUITE, parallel=2)
    assert doubled["teachers"] == pytest.approx(2 * base["teachers"]) and doubled["sweep"] > base["sweep"]
    quick = load_config("tiny-quick")
    q = stage_seconds(quick, _costs(), ("lift",), SUITE, parallel=2)
    assert q["perturbed"] > 0 and sum(q.values()) < sum(base.values()) / 5


def test_the_jobs_a_folder_holds_are_left_out_of_the_estimate():
    cfg = load_config("tiny")
    whole = stage_seconds(cfg, _costs(), TASKS, SUITE, parallel=2)["sweep"]
    students = 3 * len(cfg.reproduce.train_seeds)
    runs = students * len(cfg.eval.seeds) * len(cfg.eval.device_slots)
    # two thirds of the students trained and evaluated already: a third of the sweep is left
    held = {"train": 2 * students // 3, "eval": 2 * runs // 3}
    assert stage_seconds(cfg, _costs(), TASKS, SUITE, parallel=2, held=held)["sweep"] == pytest.approx(whole / 3)
    everything = {"train": students, "eval": runs}
    assert stage_seconds(cfg, _costs(), TASKS, SUITE, parallel=2, held=everything)["sweep"] == 0.0
    trained = stage_seconds(cfg, _costs(), TASKS, SUITE, parallel=2, held={"train": students})["sweep"]
    assert 0 < trained < whole  # their evaluations still to run
