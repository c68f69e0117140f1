"""Evaluation capacity: the client shards and `--max-batch` a node needs, and how long a protocol takes.

Demand and supply are measured apart, as vla-eval sizes its runs. Demand: one shard (an env worker on
one core) spends `env_seconds` of its core per episode (reset, physics, the renders the policy is
shown: harness.sim.limits) and asks `queries` observations of the policy per episode, so N shards ask
N * queries / env_seconds observations/s while they never wait. Supply: the policy answers mu(B)
observations/s at batch B on its device (harness.eval.timing.policy_throughput, or a figure given for
the node's GPU). A plan keeps demand at most `headroom` (0.8) of the supply at the batch the shards can
form (one request per episode in flight), and predicts the episodes/min of the slower side.

Standard library only: the arithmetic a lab runs on a laptop measurement plus one GPU figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

HEADROOM = 0.8  # demand kept at most this share of supply: a queue near saturation waits unboundedly


@dataclass(frozen=True)
class EpisodeWork:
    """One episode's cost to a shard: its core's seconds and its policy calls."""

    steps: int  # control steps (a protocol's step limit: every episode a failure, the worst case)
    env_seconds: float  # one core's time: the reset, the steps' physics, the renders the policy sees
    queries: int  # policy calls: one per replan interval


def episode_work(physics_steps_per_s: float, renders_per_s: dict[str, float], reset_s: float, steps: int,
                 replan_every: int, render_step_s: float | None = None) -> EpisodeWork:
    """An episode of `steps` control steps on a scene with these one-core rates, rendered on demand
    (each view drawn once per policy call; the reset's first observation is in `reset_s`).

    `render_step_s`, where measured (harness.sim.limits: a step drawing every view against one drawing
    none, through the env's own step), is what drawing the views costs an episode per policy call; the
    per-view rates (each camera drawn alone in a loop) stand in for it where it is not."""
    queries = max(1, math.ceil(steps / replan_every))
    per_call = render_step_s if render_step_s else sum(1 / r for r in renders_per_s.values())
    return EpisodeWork(steps, reset_s + steps / physics_steps_per_s + (queries - 1) * per_call, queries)


def work_of(rates: dict, steps: int, replan_every: int) -> EpisodeWork:
    """episode_work from the rates predict() takes (scene_rates' or parse_rates')."""
    return episode_work(rates["physics_steps_per_s"], rates["renders_per_s"], rates["reset_s"], steps, replan_every,
                        rates.get("render_step_s"))


def supply_at(supply: dict[int, float], batch: int) -> float:
    """Observations/s at `batch` from measured points: linear between them, the largest measured
    batch's rate beyond it (no extrapolation upward), batch 1's below."""
    points = sorted(supply.items())
    if batch <= points[0][0]:
        return points[0][1] * batch / points[0][0] if batch < points[0][0] else points[0][1]
    for (b0, r0), (b1, r1) in zip(points, points[1:], strict=False):
        if batch <= b1:
            return r0 + (r1 - r0) * (batch - b0) / (b1 - b0)
    return points[-1][1]


@dataclass(frozen=True)
class Node:
    """What a machine offers an evaluation job."""

    cores: int
    supply: dict[int, float]  # policy observations/s at batch B on the policy's device
    accelerator: bool  # True: the policy runs on a GPU (its server keeps `reserved` cores); False: on these cores
    reserved: int = 1  # cores the policy's process keeps on a GPU node (its host side: decode, batching)
    label: str = ""
    # seconds a call costs a worker that waits for it beyond the forward's time at `supply`: the
    # transport, and a forward begun on a core that idled while the worker stepped (measured:
    # harness.eval.timing.call_round_trip; 0 where not measured, e.g. a given GPU figure)
    call_overhead_s: float = 0.0


@dataclass(frozen=True)
class Choice:
    shards: int
    slots: int
    max_batch: int
    demand: float  # observations/s the shards ask while never waiting
    supply: float  # observations/s the policy answers at max_batch
    episodes_per_min: float
    bound: str  # "env" or "policy": which side sets the rate
    env_seconds: float = 0.0  # one core's seconds per episode

    @property
    def ahead(self) -> bool:
        return self.demand <= HEADROOM * self.supply


def waited_call_s(node: Node, batch: int) -> float:
    """What one policy call costs a worker that waits for it: the batch's forward plus the node's
    measured overhead (transport, a forward begun on a core that idled)."""
    return batch / supply_at(node.supply, batch) + node.call_overhead_s


def rate(work: EpisodeWork, node: Node, shards: int, slots: int, batch: int) -> tuple[float, str]:
    """(episodes/min, the bound) of `shards` workers with `slots` episodes in flight each, the policy
    answering at `batch`. With one slot a worker waits for each answer (at the batch's latency); with
    two or more it steps another episode meanwhile. On a CPU node the policy's work shares the cores.

    A waited-for call costs the batch's forward plus the node's measured `call_overhead_s`."""
    mu = supply_at(node.supply, batch)
    wait = 0.0 if slots > 1 else work.queries * waited_call_s(node, batch)
    if node.accelerator:
        env = 60 * shards / (work.env_seconds + wait)
        policy = 60 * mu / work.queries
        return (env, "env") if env <= policy else (policy, "policy")
    # CPU: every core's time goes to env work or policy work (mu measured on one core's threads)
    busy = min(shards + (1 if slots > 1 else 0), node.cores)
    cores = 60 * busy / (work.env_seconds + work.queries / mu)
    worker = 60 * shards / (work.env_seconds + wait)
    return (cores, "policy") if cores <= worker else (worker, "env")


def option(work: EpisodeWork, node: Node, shards: int, slots: int, max_batch: int | None = None) -> Choice:
    """`shards` workers with the smallest batch that keeps supply ahead of their demand (at most one
    request per episode in flight, and at most `max_batch`)."""
    demand = shards * work.queries / work.env_seconds
    in_flight = shards * slots if max_batch is None else min(shards * slots, max_batch)
    batch = next((b for b in range(1, in_flight + 1) if demand <= HEADROOM * supply_at(node.supply, b)), in_flight)
    eps, bound = rate(work, node, shards, slots, batch)
    return Choice(shards, slots, batch, demand, supply_at(node.supply, batch), eps, bound, work.env_seconds)


def shard_limit(node: Node) -> int:
    """Env workers a node runs: a GPU node's policy server keeps `reserved` cores; on a CPU node the
    policy's work shares the cores with the workers' (rate() counts it)."""
    return max(1, node.cores - node.reserved) if node.accelerator else node.cores


@dataclass(frozen=True)
class ProtocolPart:
    name: str
    episodes: int  # per run
    max_steps: int


@dataclass(frozen=True)
class Protocol:
    name: str
    parts: tuple[ProtocolPart, ...]
    replan_every: int
    runs: int  # evaluation runs per checkpoint (eval seeds x device slots)

    @property
    def episodes(self) -> int:
        return sum(p.episodes for p in self.parts)


def paper_protocol(name: str) -> Protocol:
    """The paper's evaluation protocols, from the benchmarks' registries: LIBERO's four suites (10 tasks
    x 50 episodes each, per-suite step limits) and RoboCasa-GR1's 24 tasks x 20 episodes, each run by
    2 eval seeds x 2 GPU types."""
    if name == "libero":
        from harness.benchmarks.libero import EPISODES_PER_TASK, REPLAN, SUITES

        parts = tuple(ProtocolPart(s.name, s.n_tasks * EPISODES_PER_TASK, s.max_steps) for s in SUITES.values())
        return Protocol("libero", parts, REPLAN, 4)
    if name == "robocasa-gr1":
        from harness.benchmarks.robocasa import EPISODES_PER_TASK, MAX_STEPS, REPLAN, TASKS

        return Protocol("robocasa-gr1", (ProtocolPart("gr1", len(TASKS) * EPISODES_PER_TASK, MAX_STEPS),), REPLAN, 4)
    raise ValueError(f"no paper protocol named {name!r} (known: libero, robocasa-gr1)")


@dataclass(frozen=True)
class Prediction:
    protocol: Protocol
    node: Node
    shards: int
    slots: int
    max_batch: int  # the largest batch any part needs: the job's --max-batch
    parts: tuple[tuple[ProtocolPart, Choice], ...]
    minutes_per_run: float  # one run's episodes at the plan's rates, with start-up
    startup_s: float
    considered: tuple[tuple[int, float, bool], ...]  # (shards, minutes per run, supply ahead on every part)

    @property
    def episodes_per_min(self) -> float:
        return self.protocol.episodes / (self.minutes_per_run - self.startup_s / 60)

    @property
    def hours(self) -> float:
        """All the protocol's runs, one after another on one such node."""
        return self.minutes_per_run * self.protocol.runs / 60


def predict(protocol: Protocol, node: Node, rates: dict, slots: int = 2, max_batch: int | None = None,
            startup_s: float = 60.0) -> Prediction:
    """One job setting for the whole protocol (a run is one job: its workers and --max-batch hold for
    every part) and one run's minutes, every episode at its part's step limit (the worst case). The
    setting is the one with the fewest minutes among the shard counts whose supply stays ahead of
    demand on every part (the fewest shards on a tie; one shard if none stays ahead). `rates`: one
    core's physics_steps_per_s, renders_per_s (per view) and reset_s for the benchmark's scenes."""
    works = [(part, work_of(rates, part.max_steps, protocol.replan_every)) for part in protocol.parts]
    options = []
    for n in range(1, shard_limit(node) + 1):
        chosen = tuple((part, option(work, node, n, slots, max_batch)) for part, work in works)
        minutes = startup_s / 60 + sum(part.episodes / c.episodes_per_min for part, c in chosen)
        options.append((n, minutes, all(c.ahead for _, c in chosen), chosen))
    ahead = [o for o in options if o[2]] or options[:1]
    n, minutes, _, chosen = min(ahead, key=lambda o: (round(o[1], 6), o[0]))
    return Prediction(protocol, node, n, slots, max(c.max_batch for _, c in chosen), chosen, minutes, startup_s,
                      tuple((o[0], o[1], o[2]) for o in options))


def config_protocol(step_limits: dict[str, int], episodes_per_task: int, replan_every: int, runs: int,
                    name: str = "config") -> Protocol:
    """A run config's own protocol: each task's episodes at its step limit."""
    parts = tuple(ProtocolPart(task, episodes_per_task, steps) for task, steps in step_limits.items())
    return Protocol(name, parts, replan_every, runs)


def parse_supply(text: str) -> dict[int, float]:
    """'1:120,8:800,32:2400' -> {batch: observations/s}."""
    out = {}
    for item in text.split(","):
        b, sep, r = item.partition(":")
        try:
            batch, obs = int(b), float(r)
        except ValueError:
            batch, obs = 0, 0.0
        if not sep or batch < 1 or not math.isfinite(obs) or obs <= 0:
            raise ValueError(f"policy supply {text!r}: give batch:observations/s pairs, e.g. 1:120,8:800 "
                             "(batches >= 1, rates > 0)")
        out[batch] = obs
    return out


def parse_rates(text: str) -> dict:
    """'physics=400,render=150,reset=0.2' (one core: steps/s, renders/s per view, seconds) -> the rates
    predict() takes."""
    try:
        given = {k: float(v) for k, v in (item.split("=", 1) for item in text.split(","))}
    except ValueError:
        given = {}
    if set(given) != {"physics", "render", "reset"} or not all(math.isfinite(v) and v > 0 for v in given.values()):
        raise ValueError(f"--env-rates {text!r}: give physics=STEPS_PER_S,render=RENDERS_PER_S,reset=SECONDS "
                         "(one core, each > 0), e.g. physics=400,render=150,reset=0.2")
    return {"physics_steps_per_s": given["physics"], "renders_per_s": {"view": given["render"]},
            "reset_s": given["reset"]}


def format_prediction(p: Prediction, rates: dict, rates_from: str, supply_from: str) -> str:
    node = p.node
    device = "a GPU" if node.accelerator else "these CPU cores"
    lines = [f"evaluation plan: {p.protocol.name} ({p.protocol.episodes:,} episodes per run x {p.protocol.runs} runs, "
             f"replan every {p.protocol.replan_every}) on a node of {node.cores} cores, the policy on {device}"
             + (f" ({node.label})" if node.label else ""),
             "  demand, one core (" + rates_from + f"): {rates['physics_steps_per_s']:.0f} physics steps/s, renders "
             + ", ".join(f"{v} {r:.0f}/s" for v, r in rates["renders_per_s"].items())
             + f", reset {rates['reset_s'] * 1e3:.0f} ms"
             + (f", a step drawing every view {rates['render_step_s'] * 1e3:.1f} ms more than one drawing none"
                if rates.get("render_step_s") else ""),
             f"  supply ({supply_from}): " + ", ".join(f"{r:.0f} obs/s at batch {b}" for b, r in sorted(node.supply.items()))
             + (f"; a waited-for call {node.call_overhead_s * 1e3:.1f} ms beyond its forward" if node.call_overhead_s or not node.accelerator else ""),
             f"  {'part':<16} {'episodes':>8} {'steps':>6} {'env s/episode':>13} {'demand obs/s':>12} "
             f"{'supply obs/s':>12} {'episodes/min':>12} {'bound':>6}"]
    for part, c in p.parts:
        lines.append(f"  {part.name:<16} {part.episodes:>8} {part.max_steps:>6} {c.env_seconds:>13.1f} "
                     f"{c.demand:>12.1f} {c.supply:>12.1f} {c.episodes_per_min:>12.1f} {c.bound:>6}")
    lines.append(f"  plan: {p.shards} client shard{'' if p.shards == 1 else 's'} (eval.workers={p.shards}, eval.env_slots={p.slots}), "
                 f"--max-batch {p.max_batch}: demand stays within {HEADROOM:.0%} of supply"
                 + ("" if all(c.ahead for _, c in p.parts) else " NOWHERE: the policy is the bottleneck at any shard count"))
    lines.append(f"  predicted: {p.episodes_per_min:.1f} episodes/min, {p.minutes_per_run:.{0 if p.minutes_per_run >= 10 else 1}f} min per run "
                 f"({p.startup_s:.0f} s start-up), {p.hours:.1f} h for the {p.protocol.runs} runs on one such node; "
                 "every episode at its step limit (the worst case: successes end sooner)")
    lines.append("  shard counts considered (minutes per run; * = supply ahead of demand on every part): "
                 + ", ".join(f"{n}: {m:.0f}{'*' if ok else ''}" for n, m, ok in p.considered))
    return "\n".join(lines)
