"""`thaw bench eval-plan`: client shards, --max-batch and a protocol's wall time from measured env demand
and policy supply (harness.eval.capacity)."""

import re

import pytest
from eval_fixtures import save_tiny_policy

from harness.cli import main
from harness.eval import capacity
from harness.eval.capacity import Node, episode_work, option, paper_protocol, predict, supply_at

RATES = {"physics_steps_per_s": 400.0, "renders_per_s": {"a": 100.0, "b": 100.0}, "reset_s": 0.5}


def test_supply_is_interpolated_between_measured_batches_and_not_extrapolated_upward():
    s = {1: 100.0, 8: 400.0}
    assert supply_at(s, 1) == 100 and supply_at(s, 8) == 400
    assert supply_at(s, 4) == pytest.approx(100 + 300 * 3 / 7)
    assert supply_at(s, 64) == 400  # beyond the largest measurement: its rate, never more


def test_an_episode_costs_its_reset_its_physics_and_one_render_of_each_view_per_policy_call():
    w = episode_work(400, {"a": 100, "b": 50}, 0.5, steps=200, replan_every=5)
    assert w.queries == 40
    # the reset renders the first observation; the other 39 calls render both views
    assert w.env_seconds == pytest.approx(0.5 + 200 / 400 + 39 / 100 + 39 / 50)


def test_shards_stop_where_supply_would_fall_behind_demand():
    """A GPU answering 240 obs/s at most: each shard asks 40 calls per 2.18 s of env work, so about
    18 obs/s; supply stays 25% ahead (demand <= 0.8 supply) up to 10 shards, not beyond."""
    w = episode_work(*RATES.values(), steps=200, replan_every=5)
    node = Node(cores=32, supply={1: 30.0, 16: 240.0}, accelerator=True)
    p = predict(capacity.Protocol("t", (capacity.ProtocolPart("t", 100, 200),), 5, 1), node, RATES, slots=2)
    per_shard = w.queries / w.env_seconds
    assert p.shards == int(0.8 * 240 / per_shard)
    chosen = p.parts[0][1]
    assert chosen.ahead and chosen.demand <= 0.8 * chosen.supply
    assert not option(w, node, p.shards + 1, 2).ahead
    # the env side sets the rate while the policy keeps up
    assert chosen.bound == "env" and chosen.episodes_per_min == pytest.approx(60 * p.shards / w.env_seconds)
    assert p.minutes_per_run == pytest.approx(1 + 100 / chosen.episodes_per_min)


def test_one_slot_workers_wait_for_their_answers_and_a_cpu_policy_shares_the_cores():
    w = episode_work(*RATES.values(), steps=200, replan_every=5)
    gpu = Node(cores=8, supply={1: 50.0, 8: 200.0}, accelerator=True)
    one, two = option(w, gpu, 2, 1), option(w, gpu, 2, 2)
    assert one.episodes_per_min < two.episodes_per_min  # one slot: the env idles while the policy answers
    cpu = Node(cores=2, supply={1: 50.0, 8: 200.0}, accelerator=False)
    # two cores: one env worker and the policy beside it; the policy's time comes out of the cores
    c = option(w, cpu, 1, 2)
    assert c.episodes_per_min == pytest.approx(min(60 * 2 / (w.env_seconds + w.queries / supply_at(cpu.supply, c.max_batch)),
                                                   60 / w.env_seconds))


def test_the_paper_protocols_are_the_registries_budgets():
    libero, gr1 = paper_protocol("libero"), paper_protocol("robocasa-gr1")
    assert libero.episodes == 2000 and libero.runs == 4 and len(libero.parts) == 4
    assert gr1.episodes == 480 and gr1.runs == 4


def test_eval_plan_prints_shards_batch_and_wall_time_for_both_paper_protocols(capsys):
    for protocol in ("libero", "robocasa-gr1"):
        assert main(["bench", "eval-plan", "--protocol", protocol, "--cores", "16", "--gpu-obs-per-s", "1:40,8:250,32:700",
                     "--env-rates", "physics=300,render=60,reset=1.5"]) == 0
        out = capsys.readouterr().out
        m = re.search(r"plan: (\d+) client shards? \(eval.workers=\d+, eval.env_slots=2\), --max-batch (\d+)", out)
        assert m and 1 <= int(m[1]) <= 15 and int(m[2]) >= 1, out
        assert re.search(r"predicted: [\d.]+ episodes/min, [\d.]+ min per run .*, [\d.]+ h for the 4 runs", out), out


@pytest.mark.parametrize("argv, message", [
    (["--gpu-obs-per-s", "8"], "give batch:observations/s pairs"),
    (["--gpu-obs-per-s", "0:10"], "batches >= 1"),
    (["--gpu-obs-per-s", "1:10", "--env-rates", "physics=1"], "--env-rates 'physics=1'"),
    ([], "give a checkpoint to measure"),
    (["--gpu-obs-per-s", "1:10", "--startup-s", "-5"], "--startup-s -5.0"),
    (["--gpu-obs-per-s", "1:10", "--env-rates", "physics=nan,render=60,reset=1"], "each > 0"),
])
def test_eval_plan_refuses_bad_figures_in_one_line(argv, message, capsys):
    assert main(["bench", "eval-plan", "--protocol", "libero", "--env-rates", "physics=300,render=60,reset=1.5", *argv]
                if "--env-rates" not in argv else ["bench", "eval-plan", "--protocol", "libero", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


# measures this machine's scene and policy rates (about 18 s): in .ci/run's slow group
@pytest.mark.slow
def test_eval_plan_measures_demand_and_cpu_supply_here(tmp_path, capsys):
    """No figure given: the scenes' rates are measured here and the policy's supply on one CPU thread."""
    save_tiny_policy(tmp_path / "policy")
    assert main(["bench", "eval-plan", str(tmp_path / "policy"), "eval.tasks=[lift]", "eval.episodes_per_task=2",
                 "eval.max_steps=16", "--cores", "2"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"demand, one core \(measured here on tabletop-mini: lift\): \d+ physics steps/s", out), out
    assert "supply (measured here" in out and re.search(r"plan: [12] client shards? ", out), out
    # the views priced through the env's own step, and a waited-for call's overhead measured across a pipe
    assert re.search(r"a step drawing every view [\d.]+ ms more than one drawing none", out), out
    assert re.search(r"a waited-for call [\d.]+ ms beyond its forward", out), out


@pytest.mark.slow
def test_the_plan_predicts_runs_measured_here(tmp_path, capsys):
    """The benchmark check behind docs/eval-planning.md's validation figures: an untrained policy (every
    episode runs to its limit, as the plan assumes) evaluated here at 1 and 2 workers with 1 and 2 episodes
    in flight each, against the plan's rate from this machine's measured scene rates and policy supply.
    A timing check: run it on a quiet machine (`pytest -m slow tests/test_eval_plan.py`); the default and
    CI suites leave it out."""
    from harness.eval.plan_check import TOLERANCE

    save_tiny_policy(tmp_path / "policy")
    assert main(["bench", "eval-plan", str(tmp_path / "policy"), "eval.tasks=[lift]", "eval.episodes_per_task=8",
                 "eval.max_steps=60", "--validate", "1x1,2x1,1x2,2x2"]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\s+([12])\s+([12])\s+8\s+8\s+([\d.]+)\s+([\d.]+)\s+([+-]\d+)%\s+[\d.]+/[\d.]+\s+[\d.]+/[\d.]+$", out, re.M)
    assert len(rows) == 4, out  # every episode ran to its limit
    assert all(abs(float(p) / float(m) - 1) <= TOLERANCE for _, _, p, m, _ in rows), out


def test_validate_needs_a_checkpoint_and_shapes(capsys):
    assert main(["bench", "eval-plan", "--validate", "1x1"]) == 2
    assert "give the checkpoint to evaluate" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "eval-plan", "p", "--validate", "1x0"])
    assert "WORKERSxSLOTS pairs" in capsys.readouterr().err
