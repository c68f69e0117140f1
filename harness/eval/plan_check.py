"""`thaw bench eval-plan --validate`: the capacity plan's prediction against runs measured here.

The plan (harness.eval.capacity) predicts a shard count's episodes/min from one core's scene rates and the
policy's supply, every episode at its step limit. Here both are measured on this machine, then the
config's evaluation is run at each (workers, episodes in flight) asked for, each in a fresh process
(harness.eval.timing.episodes_per_minute), with a policy that never succeeds (every episode runs to its
limit, as the plan assumes; an untrained `thaw init` policy does). What is compared is the rate inside
episodes (the workers' time from their first episode's start to their last one's end): start-up is the
plan's separate `--startup-s`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from harness.config_schema import RunConfig

TOLERANCE = 0.15  # a prediction within this share of the measured rate counts as validated


def validate(cfg: RunConfig, checkpoint: str, shapes: list[tuple[int, int]], rounds: int = 1) -> dict[str, Any]:
    """Prediction vs measurement for each (workers, slots) in `shapes` on this machine's cores."""
    from harness.eval import capacity, timing
    from harness.sim.cpu_share import available_cores
    from harness.sim.registry import get_benchmark

    tasks = [t.name for t in get_benchmark(cfg.data.benchmark).resolve_tasks(cfg.eval.tasks or cfg.data.tasks)]
    limits = get_benchmark(cfg.data.benchmark).step_limits(cfg.eval.tasks or cfg.data.tasks, cfg.eval.max_steps)
    cores = available_cores()
    batches = sorted({1, 2, 4, *(min(w * s, 32) for w, s in shapes)})
    rates = timing.scene_rates(cfg.data.benchmark, tasks, cfg.data.camera_size, cfg.model.views)
    supply = timing.cpu_supply(checkpoint, batches)
    overhead = timing.cpu_call_overhead(checkpoint, rates, max(limits.values()), cfg.eval.replan_every)
    node = capacity.Node(cores, supply, accelerator=False, call_overhead_s=overhead)
    rows = []
    for workers, slots in shapes:
        run_cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, max_batch=max(cfg.eval.max_batch,
                                                                                           workers * slots)))
        [measured] = timing.episodes_per_minute(run_cfg, checkpoint, [workers], slots=[slots], rounds=rounds)
        steps = [e["steps"] for e in measured["rows"]]
        # the plan's rate for the episodes this run actually had (each ran to its limit if the policy never
        # succeeded), part by part as the plan counts them, their times summed
        minutes, env_s, call_s = 0.0, 0.0, 0.0
        for task, limit in limits.items():
            n = sum(1 for e in measured["rows"] if e["task"] == task)
            if not n:
                continue
            work = capacity.work_of(rates, limit, cfg.eval.replan_every)
            choice = capacity.option(work, node, workers, slots, workers * slots)
            minutes += n / choice.episodes_per_min
            env_s += n * work.env_seconds
            call_s += n * work.queries * capacity.waited_call_s(node, choice.max_batch)
        predicted = len(steps) / minutes
        # where the workers' time went in the run, beside the plan's figures for the same (harness.eval.workers)
        spent = measured["worker_spent"]
        requests = sum(w["requests"] for w in spent) or 1
        queries = sum(e["queries"] for e in measured["rows"]) or 1
        rows.append({"workers": workers, "slots": slots, "episodes": len(steps),
                     "at_limit": sum(s >= limits[e["task"]] for s, e in zip(steps, measured["rows"], strict=True)),
                     "predicted_per_min": predicted, "measured_per_min": measured["in_episode_per_min"],
                     "error": predicted / measured["in_episode_per_min"] - 1,
                     "env_s_per_episode": (env_s / len(steps), sum(w["env_s"] for w in spent) / len(steps)),
                     "call_ms": (1e3 * call_s / queries, 1e3 * sum(w["round_trip_s"] for w in spent) / requests)})
    return {"cores": cores, "rates": rates, "supply": supply, "call_overhead_s": overhead, "rows": rows, "tasks": tasks}


def format_validation(result: dict[str, Any]) -> str:
    r = result["rates"]
    lines = [f"evaluation plan vs measured runs here ({result['cores']} cores; {', '.join(result['tasks'])}): "
             f"one core {r['physics_steps_per_s']:.0f} physics steps/s, renders "
             + ", ".join(f"{v} {x:.0f}/s" for v, x in r["renders_per_s"].items())
             + f", reset {r['reset_s'] * 1e3:.0f} ms, a rendered step {r.get('render_step_s', 0) * 1e3:.1f} ms more; policy "
             + ", ".join(f"{x:.0f} obs/s at batch {b}" for b, x in sorted(result["supply"].items()))
             + f", a waited-for call {result.get('call_overhead_s', 0) * 1e3:.1f} ms beyond its forward",
             f"  {'workers':>7} {'slots':>5} {'episodes':>8} {'at limit':>8} {'predicted/min':>13} "
             f"{'measured/min':>12} {'error':>7} {'env s/episode plan/run':>22} {'call ms plan/run':>16}"]
    for row in result["rows"]:
        lines.append(f"  {row['workers']:>7} {row['slots']:>5} {row['episodes']:>8} {row['at_limit']:>8} "
                     f"{row['predicted_per_min']:>13.1f} {row['measured_per_min']:>12.1f} {row['error']:>+7.0%} "
                     f"{'{:.3f}/{:.3f}'.format(*row['env_s_per_episode']):>22} {'{:.1f}/{:.1f}'.format(*row['call_ms']):>16}")
    worst = max(abs(row["error"]) for row in result["rows"])
    lines.append(f"  worst error {worst:.0%} (validated within {TOLERANCE:.0%}: {'yes' if worst <= TOLERANCE else 'NO'}); "
                 "measured: the rate inside episodes (start-up excluded, as the plan's --startup-s is)")
    lines.append("  env s/episode: the plan's env work per episode against the workers' time inside their episodes' "
                 "own code in the run; call ms: the plan's forward plus measured overhead per call against the run's "
                 "mean round trip per request (with 2+ slots a round trip includes the other episodes' steps)")
    return "\n".join(lines)
