"""Evaluation jobs sized from the capacity plan: workers, episodes in flight, `--max-batch` and time limit.

A profile's `eval_plan` section gives the figures a plan needs (docs/eval-planning.md)::

    eval_plan:
      supply: {a100: "1:150,8:900,32:2400"}       # policy observations/s at batch B on each slot's GPU
      env_rates: {libero: "physics=300,render=60,reset=1.5"}   # one core, in the benchmark's environment
      margin: 1.25                                # time limit = predicted minutes x margin
      reserved_cores: 1                           # kept by the policy server on a GPU node

With them, each evaluation job of a paper benchmark (one run: one checkpoint, one eval seed, one slot)
is planned by harness.eval.capacity.predict on the job's node (its `cpus`, its slot's supply): the plan's
shard count becomes `eval.workers`, its batch `eval.max_batch`, and its predicted minutes times the margin
the job's `time_min` unless the spec pins one. Without figures for a job's slot and benchmark its time
limit is the worst-case budget (sweeps.resources.eval_budget: a fixed rate per core) where the spec sizes
its evaluations (`resources.eval`), the profile's otherwise, and its workers stay the config's. Workers, episodes in flight and batch size are result-neutral (harness.config), so sizing
changes no stage id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from harness.eval import capacity
from sweeps.spec import SpecError

PLAN_KEYS = ("supply", "env_rates", "margin", "reserved_cores")
SIZED_KEYS = ("workers", "env_slots", "max_batch")  # the eval settings a plan sets


@dataclass(frozen=True)
class PlanFigures:
    supply: dict[str, dict[int, float]] = field(default_factory=dict)  # slot -> {batch: obs/s}
    env_rates: dict[str, dict[str, Any]] = field(default_factory=dict)  # benchmark -> capacity rates
    margin: float = 1.25
    reserved_cores: int = 1


def parse_plan(where: str, body: Any) -> PlanFigures | None:
    """A profile's `eval_plan` section, checked; None where it has none."""
    if body is None:
        return None
    if not isinstance(body, dict):
        raise SpecError(f"{where}: eval_plan must be a mapping ({', '.join(PLAN_KEYS)})")
    unknown = sorted(set(body) - set(PLAN_KEYS))
    if unknown:
        raise SpecError(f"{where}: eval_plan.{unknown[0]}: unknown key (keys: {', '.join(PLAN_KEYS)})")

    def figures(key: str, parse) -> dict:
        section = body.get(key) or {}
        if not isinstance(section, dict):
            raise SpecError(f"{where}: eval_plan.{key} must be a mapping of name -> figures")
        out = {}
        for name, text in section.items():
            try:
                out[str(name)] = parse(str(text))
            except ValueError as exc:
                raise SpecError(f"{where}: eval_plan.{key}.{name}: {exc}") from None
        return out

    margin, reserved = body.get("margin", 1.25), body.get("reserved_cores", 1)
    if isinstance(margin, bool) or not isinstance(margin, int | float) or not math.isfinite(margin) or margin < 1:
        raise SpecError(f"{where}: eval_plan.margin must be a number >= 1 (the time limit over the prediction), "
                        f"got {margin!r}")
    if isinstance(reserved, bool) or not isinstance(reserved, int) or reserved < 0:
        raise SpecError(f"{where}: eval_plan.reserved_cores must be an integer >= 0, got {reserved!r}")
    return PlanFigures(figures("supply", capacity.parse_supply), figures("env_rates", capacity.parse_rates),
                       float(margin), reserved)


@dataclass(frozen=True)
class Sizing:
    """One evaluation job's settings and time, and where they came from."""

    eval: dict[str, int]  # the SIZED_KEYS the job's config gets ({} = the config's own)
    predicted_min: float  # one run's minutes: the plan's, or the worst-case budget's
    time_min: int  # the job's time limit (the prediction with its margin)
    source: str  # "plan" or "worst-case budget"


def job_protocol(config: dict[str, Any]) -> capacity.Protocol | None:
    """One evaluation job's episodes: its paper benchmark's protocol at the config's episodes per task,
    replan interval and step cap, one run; None for a benchmark without a paper protocol."""
    bench = config["data"]["benchmark"]
    try:
        paper = capacity.paper_protocol(bench)
    except ValueError:
        return None
    from sweeps.resources import registry_episodes_per_task

    ev = config["eval"]
    scale = int(ev["episodes_per_task"]) / registry_episodes_per_task(bench)
    cap = ev.get("max_steps")
    parts = tuple(capacity.ProtocolPart(p.name, max(1, round(p.episodes * scale)),
                                        min(p.max_steps, cap) if cap else p.max_steps) for p in paper.parts)
    return capacity.Protocol(bench, parts, int(ev["replan_every"]), 1)


def size(config: dict[str, Any], slot: str, res: dict[str, Any], figures: PlanFigures | None,
         spec_sized: bool = False) -> Sizing | None:
    """The sizing of one evaluation job (`res`: its resources before sizing). None where its benchmark has
    no paper protocol (a tabletop evaluation), or where the profile has no figures for its slot and
    benchmark and the spec does not size its evaluations (`spec_sized`: a `resources.eval` section, as the
    paper specs have): such a job keeps the profile's generic resources."""
    protocol = job_protocol(config)
    if protocol is None:
        return None
    bench, cpus = config["data"]["benchmark"], int(res.get("cpus") or 1)
    supply = (figures.supply.get(slot) if figures else None)
    rates = (figures.env_rates.get(bench) if figures else None)
    margin = figures.margin if figures else 1.0
    if supply is None or rates is None:
        if not spec_sized:
            return None
        from sweeps.resources import eval_budget

        minutes = eval_budget(bench, cpus)["time_min"] * protocol.episodes / capacity.paper_protocol(bench).episodes
        return Sizing({}, minutes, max(1, math.ceil(minutes)), "worst-case budget")
    node = capacity.Node(cpus, supply, accelerator=True, reserved=figures.reserved_cores, label=slot)
    slots = int(config["eval"].get("env_slots") or 2)
    p = capacity.predict(protocol, node, rates, slots=slots)
    return Sizing({"workers": p.shards, "env_slots": p.slots, "max_batch": p.max_batch}, p.minutes_per_run,
                  max(1, math.ceil(p.minutes_per_run * margin)), "plan")
