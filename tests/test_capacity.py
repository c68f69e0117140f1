"""The capacity model's inputs as an episode and a waiting worker meet them (harness.eval.capacity):
the views drawn through the env's own step, and a waited-for policy call's cost beyond its forward."""

import pytest
from eval_fixtures import save_tiny_policy

from harness.eval import timing
from harness.eval.capacity import Node, episode_work, option, supply_at, work_of

RATES = {"physics_steps_per_s": 400.0, "renders_per_s": {"a": 100.0, "b": 100.0}, "reset_s": 0.5}


def test_a_measured_rendered_step_prices_the_views_instead_of_each_cameras_draw_alone():
    w = episode_work(400, {"a": 100, "b": 50}, 0.5, steps=200, replan_every=5, render_step_s=0.012)
    assert w.env_seconds == pytest.approx(0.5 + 200 / 400 + 39 * 0.012)
    # without it (a lab's given rates), the per-view rates as before
    assert work_of(RATES, 200, 5).env_seconds == pytest.approx(0.5 + 200 / 400 + 39 * 2 / 100)
    assert work_of({**RATES, "render_step_s": 0.012}, 200, 5) == episode_work(400, {"a": 100, "b": 100}, 0.5, 200, 5,
                                                                            0.012)


def test_a_one_slot_worker_waits_for_the_forward_and_the_calls_measured_overhead():
    w = episode_work(*RATES.values(), steps=200, replan_every=5)
    supply = {1: 50.0, 8: 200.0}
    plain, measured = Node(8, supply, accelerator=True), Node(8, supply, accelerator=True, call_overhead_s=0.01)
    one = option(w, measured, 1, 1)
    assert one.episodes_per_min == pytest.approx(60 / (w.env_seconds + w.queries * (1 / 50 + 0.01)))
    assert one.episodes_per_min < option(w, plain, 1, 1).episodes_per_min
    # a worker with two episodes in flight steps the other meanwhile: the overhead is not on its path
    assert option(w, measured, 1, 2).episodes_per_min == option(w, plain, 1, 2).episodes_per_min
    # at a bigger batch the forward grows and the overhead stays one per call
    batch = option(w, measured, 2, 1, max_batch=2).max_batch
    assert option(w, measured, 2, 1, max_batch=2).episodes_per_min == pytest.approx(
        60 * 2 / (w.env_seconds + w.queries * (batch / supply_at(supply, batch) + 0.01)))


def test_a_waited_for_call_is_timed_from_another_process_across_a_pipe(tmp_path):
    save_tiny_policy(tmp_path / "policy")
    m = timing.call_round_trip(str(tmp_path / "policy"), gap_s=0.01, calls=5, warmup=1)
    # each round trip holds its forward (and the transport): so do their medians
    assert m["round_trip_s"] >= m["forward_s"] > 0 and m["forward_loop_s"] > 0 and m["gap_s"] == 0.01


@pytest.mark.slow
def test_the_rendered_step_is_timed_only_for_the_plan_that_reads_it():
    from harness.sim import limits

    plain = limits.measure("tabletop-mini", "lift", 64, ("agentview", "wrist"), steps=20, renders=8)
    planned = limits.measure("tabletop-mini", "lift", 64, ("agentview", "wrist"), steps=20, renders=8, render_step=True)
    assert plain.render_step_s == 0.0  # reproduce's estimate and the benches pay no extra steps
    assert planned.render_step_s > 0.0  # drawing two views costs a step something


def test_a_first_steps_one_time_cost_is_left_out_of_the_step_rate(monkeypatch):
    # robosuite's controllers are numba functions compiled on their first call: in a fresh install
    # that one-time cost read as a 260 ms step and reproduce announced hours instead of minutes
    import time

    from harness.sim import limits
    from harness.sim.env import TabletopEnv

    step, calls = TabletopEnv.step, []

    def first_call_compiles(self, *args, **kwargs):
        calls.append(None)
        if len(calls) == 1:
            time.sleep(2.0)
        return step(self, *args, **kwargs)

    monkeypatch.setattr(TabletopEnv, "step", first_call_compiles)
    rates = limits.SimRates(**limits._measure("tabletop-mini", "lift", 32, ("agentview",), 20, 4, False))
    assert 20 / rates.physics_steps_per_s < 1.0  # the 2 s are not in the 20 timed steps
