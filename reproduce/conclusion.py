"""The report's plain statements: what a reproduction's comparisons resolved, and what they could not.

Whatever the numbers are, they are said as they are: the effect with its paired CI, whether the
world-model teacher beats the same-size control, the CI's half-width against the width the preset
was sized for, and the power the run had.
"""

from __future__ import annotations

import math

import pandas as pd

from analysis.load import Results
from analysis.report import Group, comparison, select

HALF_WIDTH_TARGET = 8.0  # points: the default preset's evaluation is sized for a paired 95% CI this narrow


def _interval(c: dict) -> str:
    """The headline interval: over training seeds (the method) where there are two or more, with the
    episode-only interval beside it as what it is, a statement about these checkpoints."""
    where = (f"over {c['episodes']} matched episodes ({c['scenes']} distinct scenes) on {c['tasks']} task(s)")
    if c.get("seeds", 1) > 1:
        low, high = c["checkpoints"]
        return (f"{c['diff']:+.1f} points, 95% method CI [{c['low']:+.1f}, {c['high']:+.1f}] (half-width "
                f"{c['half_width']:.1f}; {c['seeds']} training seeds resampled, then matched episodes within them) "
                f"{where}; these checkpoints: 95% paired CI [{low:+.1f}, {high:+.1f}] (episodes only, nothing "
                "about retraining)")
    return (f"{c['diff']:+.1f} points, 95% paired CI [{c['low']:+.1f}, {c['high']:+.1f}] (half-width "
            f"{c['half_width']:.1f}; these checkpoints: one training seed, so nothing about retraining) {where}")


def _verdict(c: dict, gain: str, loss: str) -> str:
    if c["high"] == c["low"]:
        return ("not resolved: every matched pair had the same outcome, so the bootstrap interval has no width "
                "and rules nothing out.")
    if c["resolved"]:
        return f"resolved: {gain if c['diff'] > 0 else loss}."
    return (f"not resolved: the interval includes 0, so the run cannot tell a difference from none; it rules "
            f"out a gain above {max(c['high'], 0.0) + 0.0:.1f} points and a loss beyond {max(-c['low'], 0.0) + 0.0:.1f}.")


def floors(res: Results, groups: list[Group]) -> list[str]:
    """Tasks on which every episode of every group has the same outcome: they add matched episodes but
    no information about a difference (the CI's width there is zero by construction)."""
    outcomes = pd.concat([select(res, g)[1][["task", "success"]] for g in groups])
    rates = outcomes.groupby("task", sort=False)["success"].mean()
    return [f"{task} ({'every' if rate == 1 else 'no'} episode succeeded)" for task, rate in rates.items()
            if rate in (0.0, 1.0)]


def width_verdict(half_width: float, target: float, tasks: int, flat: list[str]) -> str:
    """Whether a width target is met, said as "met" only when every task that makes the task-averaged
    interval varied: a task where every arm is at 0% (or 100%) adds a zero to the average, so it
    narrows the interval by construction, not by evidence."""
    informative = tasks - len(flat)
    if informative <= 0:
        return "not met in any useful sense: no task varied"
    if flat:
        alone = half_width * tasks / informative  # the average over the varying tasks only
        return (f"not met as sized: {len(flat)} of {tasks} task(s) had every arm at the same outcome in every "
                f"episode ({', '.join(flat)}), so they carry no information and narrow the averaged interval by "
                f"construction; over the {informative} task(s) that varied it is about {alone:.1f}, "
                + ("within" if alone <= target else "beyond") + " the target")
    return "met" if half_width <= target else "not met"


def seed_power(diffs: list[float], target: float, within: float = 0.0) -> str:
    """What the training seeds' spread says about the interval's width: the seeds per arm that the
    width target takes at this spread, each seed's episodes resampled as these were
    (analysis.stats.seeds_for_half_width)."""
    from analysis.stats import method_half_width, seeds_for_half_width

    sd = float(pd.Series(diffs).std(ddof=1))
    need = seeds_for_half_width(diffs, target, within)
    at = (f"about {need} training seeds per arm (projected half-width {method_half_width(sd, need, within):.1f})"
          if need else "more training seeds than a run could afford")
    return (f"Training seeds: the {len(diffs)} seeds' paired differences (distilled-wm − baseline: "
            f"{', '.join(f'{d:+.1f}' for d in diffs)}) have an sd of {sd:.1f} points, which is what the method CI "
            f"is made of, with the resampling of each seed's episodes (sd {math.sqrt(within):.1f} points) on top; "
            f"at that spread a half-width of {target:g} points takes {at}, each evaluated as these were.")


def conclusions(res: Results, groups: dict[str, Group], lacks: str, target: float | None = HALF_WIDTH_TARGET
                ) -> list[str]:
    """Statements for the baseline / distilled-wm / distilled-control groups of one reproduction."""
    base, wm, control = groups["baseline"], groups["distilled-wm"], groups["distilled-control"]
    main = comparison(res, base, wm)
    if main.get("diff") is None:
        return [main["text"]]
    lines = [f"World-model alignment, distilled-wm − baseline: {_interval(main)}; "
             + _verdict(main, "aligning to the world model raised success", "aligning to the world model lowered success")]
    vs_control = comparison(res, control, wm)
    if vs_control.get("diff") is not None:
        lines.append("Against the same-size control teacher (an autoencoder of the present frame, so any gain it "
                     f"shares is not from predicting the future), distilled-wm − distilled-control: "
                     f"{_interval(vs_control)}; " + _verdict(vs_control, "the world model beats the control teacher",
                                                             "the control teacher beats the world model"))
    flat = floors(res, [base, wm, control])
    informative = len(flat) < main["tasks"]
    if flat and informative:
        lines.append(f"On {len(flat)} of {main['tasks']} task(s) all three policies had the same outcome in every "
                     f"episode: {', '.join(flat)}. Those episodes say nothing about a difference; the interval's width "
                     "comes from the other tasks, averaged over all of them as the paper aggregates.")
    elif flat:
        lines.append(f"On every task all three policies had the same outcome in every episode: {', '.join(flat)}. "
                     "The comparison carries no information about alignment at all.")
    resolvable = main["resolvable"]
    power = (f"about {resolvable:.1f} points" if resolvable == resolvable else "no gain at this base rate")
    seeded = main.get("seeds", 1) > 1
    lines.append(f"Power: with {main['episodes']} matched episodes a two-proportion test at 80% power resolves "
                 f"{power}" + (" (episodes only: the spread between training seeds is not in it)." if seeded else "."))
    if seeded and target is not None:
        lines.append(seed_power(main["seed_diffs"], target, main.get("episode_var", 0.0)))
    if target is not None:
        lines.append(f"The evaluation was sized for a half-width of at most {target:g} points; this run's is "
                     f"{main['half_width']:.1f} ({width_verdict(main['half_width'], target, main['tasks'], flat)}).")
    lines.append(f"What the miniature lacks relative to the paper: {lacks}")
    return lines
