"""Results stores built by the tests: runs whose protocol means and stds are the paper's.

Each row of Tables I and II gets four eval runs (2 seeds x 2 device slots). Success counts are
found by a small exact search so that, after the paper's aggregation (episode -> task -> suite
-> run, then mean and ddof=1 std over the four runs), every printed number is the paper's.
"""

from __future__ import annotations

import itertools
import math
import random

from harness import results as store

LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
PROTOCOL = [(seed, slot) for seed in (0, 1) for slot in ("a100", "rtx5090")]


def _prints_as(x: float, target: float) -> bool:
    # equal when printed to one decimal, and not within float noise of a rounding tie
    return f"{x:.1f}" == f"{target:.1f}" and abs(abs(x * 10 - math.floor(x * 10)) - 0.5) > 1e-3


def _mean_std(v):
    m = sum(v) / len(v)
    return m, math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))


def _candidates(mean: float, std: float, unit: float, total: int, width: int = 16) -> list[tuple[int, ...]]:
    """4-tuples of success counts (out of `total`, rate = count * unit %) printing as mean, std."""
    centre = round(mean / unit)
    grid = [c for c in range(centre - width, centre + width + 1) if 0 <= c <= total]
    out = []
    for combo in itertools.combinations_with_replacement(grid, 4):
        m, s = _mean_std([c * unit for c in combo])
        if _prints_as(m, mean) and _prints_as(s, std):
            out.append(combo)
    if not out:
        raise AssertionError(f"no 4-run counts give {mean}±{std} at unit {unit}")
    return out


def libero_counts(targets, avg: tuple[float, float], seed: int = 0) -> list[list[int]]:
    """Per suite, four success counts out of 500 (run r = index r), with the avg column right too."""
    rng = random.Random(seed)
    cands = [_candidates(m, s, 0.2, 500) for m, s in targets]
    for _ in range(200_000):
        pick = [list(rng.choice(c)) for c in cands]
        for p in pick:
            rng.shuffle(p)
        runs = [sum(p[r] * 0.2 for p in pick) / 4 for r in range(4)]
        m, s = _mean_std(runs)
        if _prints_as(m, avg[0]) and _prints_as(s, avg[1]):
            return pick
    raise AssertionError(f"no LIBERO counts found for {targets} / {avg}")


def spread(total: int, parts: int, cap: int, rng: random.Random) -> list[int]:
    """Split `total` successes over `parts` tasks of `cap` episodes, unevenly like real tasks."""
    weights = [rng.uniform(0.3, 1.0) for _ in range(parts)]
    counts = [min(cap, int(total * w / sum(weights))) for w in weights]
    while sum(counts) < total:
        i = rng.choice([i for i in range(parts) if counts[i] < cap])
        counts[i] += 1
    while sum(counts) > total:
        i = rng.choice([i for i in range(parts) if counts[i] > 0])
        counts[i] -= 1
    return counts


def write_eval_run(root, run_id, config, tags, benchmark, seed, slot, suite_task_counts, episodes_per_task,
                   checkpoint_id, source="trained", rng=None):
    """One eval run: suite_task_counts = {suite: [successes per task]}."""
    rng = rng or random.Random(0)
    store.write_run(root, store.RunRecord(run_id=run_id, kind="eval", config=config, tags=tags,
                                          checkpoint={"id": checkpoint_id, "source": source}))
    episodes = []
    for suite, counts in suite_task_counts.items():
        for t, k in enumerate(counts):
            outcome = [True] * k + [False] * (episodes_per_task - k)
            rng.shuffle(outcome)
            for e, ok in enumerate(outcome):
                episodes.append({"task": f"{suite}_task{t}", "suite": suite, "episode": e,
                                 "seed": seed * 100_000 + t * 1000 + e, "success": ok,
                                 "steps": 100 + e, "return": None, "wall_s": 1.0})
    store.write_eval(root, store.EvalRecord(run_id=run_id, checkpoint_id=checkpoint_id, benchmark=benchmark,
                                            eval_seed=seed, device_slot=slot,
                                            device={"gpu": slot, "torch": "2.13.0"},
                                            episodes_per_task=episodes_per_task), episodes)


def config(family="qwen3_5", weight=0.5, teacher="cosmos3-nano", layer="final"):
    return {"model": {"backbone": {"family": family}},
            "align": {"weight": weight, "teacher": teacher if weight else None, "layer": layer}}


# (row key, config, paper per-suite (mean, std), paper avg)
LIBERO_ROWS = {
    "baseline": (config(weight=0.0), [(96.6, 0.9), (96.4, 1.1), (95.6, 0.8), (92.6, 1.4)], (95.3, 0.7)),
    "ours": (config(), [(99.3, 0.6), (99.2, 0.7), (99.4, 0.5), (93.8, 1.1)], (97.9, 0.5)),
}
GR1_ROWS = {
    "released": (config(family="qwen3_vl", weight=0.0), (54.8, 2.0), "released"),
    "baseline": (config(weight=0.0), (48.2, 2.1), "trained"),
    "ours": (config(), (50.5, 2.3), "trained"),
}


def build_paper_store(root, seed: int = 0) -> None:
    """Tables I and II of the paper as a results store: 4 runs per row."""
    rng = random.Random(seed)
    for key, (cfg, targets, avg) in LIBERO_ROWS.items():
        counts = libero_counts(targets, avg, seed=seed)
        for r, (s, slot) in enumerate(PROTOCOL):
            tasks = {suite: spread(counts[i][r], 10, 50, rng) for i, suite in enumerate(LIBERO_SUITES)}
            write_eval_run(root, f"libero-{key}-s{s}-{slot}", cfg, {"study": "main", "sweep": "paper-main"},
                           "libero", s, slot, tasks, 50, f"ckpt-libero-{key}", rng=rng)
    for key, (cfg, (m, sd), source) in GR1_ROWS.items():
        totals = rng.choice(_candidates(m, sd, 100 / 480, 480))
        for r, (s, slot) in enumerate(PROTOCOL):
            tasks = {"robocasa-gr1": spread(totals[r], 24, 20, rng)}
            write_eval_run(root, f"gr1-{key}-s{s}-{slot}", cfg, {"study": "main"}, "robocasa-gr1", s, slot,
                           tasks, 20, f"ckpt-gr1-{key}", source=source, rng=rng)
