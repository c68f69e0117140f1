"""Statistics for evaluation claims: paired bootstrap, seed/device variance, power.

All rates are in percent points unless a name says otherwise (p: a proportion in [0, 1]).
Normal quantiles come from the standard library, so this needs numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import pandas as pd

from harness.errors import ThawError

_Z = NormalDist()


def z(q: float) -> float:
    return _Z.inv_cdf(q)


# --- paired difference of two checkpoints -----------------------------------------------------

@dataclass(frozen=True)
class PairedDiff:
    diff: float  # B - A, points: mean over tasks of the per-task rate difference
    low: float
    high: float
    se: float  # bootstrap standard error
    confidence: float
    pairs: int  # matched (eval seed, device slot) runs
    tasks: int
    episodes: int  # matched episode pairs


def paired_bootstrap(a: pd.DataFrame, b: pd.DataFrame, n_boot: int = 2000, confidence: float = 0.95,
                     seed: int = 0) -> PairedDiff:
    """CI of checkpoint B minus A evaluated on the same seeds and devices.

    `a` and `b`: episode rows with eval_seed, device_slot, task, episode, success. Episodes are
    matched on (eval_seed, device_slot, task, episode): the same seed gives both checkpoints the
    same initial states, which is what makes the difference paired. Matched episode pairs are
    resampled within each task (stratified), so every bootstrap draw keeps the task mix, and the
    statistic is the mean over tasks of the per-task difference (the paper's aggregation).
    """
    keys = ["eval_seed", "device_slot", "task", "episode"]
    for name, frame in (("A", a), ("B", b)):
        missing = [k for k in (*keys, "success") if k not in frame.columns]
        if missing:
            raise ThawError(f"paired bootstrap: episodes of {name} lack column '{missing[0]}'")
    m = a[[*keys, "success"]].merge(b[[*keys, "success"]], on=keys, suffixes=("_a", "_b"))
    if m.empty:
        raise ThawError("paired bootstrap: the two checkpoints share no (seed, device, task, episode); "
                        "evaluate both under the same protocol")
    d = m["success_b"].astype(float).to_numpy() - m["success_a"].astype(float).to_numpy()
    codes, _ = pd.factorize(m["task"])
    rng = np.random.default_rng(seed)
    boots = np.zeros(n_boot)
    point = 0.0
    tasks = codes.max() + 1
    for t in range(tasks):
        dt = d[codes == t]
        point += dt.mean()
        idx = rng.integers(0, dt.size, size=(n_boot, dt.size))
        boots += dt[idx].mean(axis=1)
    boots *= 100.0 / tasks
    alpha = 1 - confidence
    lo, hi = np.quantile(boots, [alpha / 2, 1 - alpha / 2])
    pairs = m[["eval_seed", "device_slot"]].drop_duplicates().shape[0]
    return PairedDiff(100.0 * point / tasks, float(lo), float(hi), float(boots.std(ddof=1)), confidence,
                      pairs, int(tasks), int(d.size))


# --- variance decomposition -------------------------------------------------------------------

@dataclass(frozen=True)
class Components:
    """Variance of one checkpoint's run scores (points^2) split into seed, device and residual.

    From a two-way crossed design (eval seeds x device slots, one run per cell) by expected mean
    squares: var_seed = (MS_seed - MS_res) / n_devices, var_device = (MS_device - MS_res) / n_seeds,
    var_residual = MS_res (the seed x device interaction plus rollout noise), negatives clipped to 0.
    `binomial` is the variance episode sampling alone would give, p(1-p)/episodes, for scale.
    """

    seed: float
    device: float
    residual: float
    total: float  # sample variance of the run scores, ddof=1
    n_seeds: int
    n_devices: int
    mean: float
    binomial: float | None = None


def variance_components(runs: pd.DataFrame, score: str = "avg", episodes: int | None = None) -> Components:
    """`runs`: one row per run with eval_seed, device_slot and `score`; replicates of a cell are averaged."""
    cell = runs.groupby(["eval_seed", "device_slot"])[score].mean().unstack("device_slot")
    if cell.isna().any().any() or cell.shape[0] < 2 or cell.shape[1] < 2:
        raise ThawError(f"variance decomposition needs every eval seed on every device slot, with >= 2 of each; "
                        f"got seeds {list(cell.index)} x slots {list(cell.columns)} (some cells missing)"
                        if cell.size else "variance decomposition: no runs")
    y = cell.to_numpy(dtype=float)
    a, b = y.shape
    grand = y.mean()
    ss_seed = b * ((y.mean(axis=1) - grand) ** 2).sum()
    ss_dev = a * ((y.mean(axis=0) - grand) ** 2).sum()
    ss_tot = ((y - grand) ** 2).sum()
    ss_res = max(ss_tot - ss_seed - ss_dev, 0.0)
    ms_seed, ms_dev, ms_res = ss_seed / (a - 1), ss_dev / (b - 1), ss_res / ((a - 1) * (b - 1))
    binom = None
    if episodes:
        p = grand / 100.0
        binom = 1e4 * p * (1 - p) / episodes
    return Components(seed=max((ms_seed - ms_res) / b, 0.0), device=max((ms_dev - ms_res) / a, 0.0),
                      residual=ms_res, total=float(np.var(y, ddof=1)), n_seeds=a, n_devices=b, mean=float(grand),
                      binomial=binom)


# --- power ------------------------------------------------------------------------------------

def episodes_per_arm(p1: float, p2: float, alpha: float = 0.05, power: float = 0.8) -> int:
    """Two-sided two-proportion z-test sample size per arm (Fleiss, no continuity correction)."""
    if not (0 < p1 < 1 and 0 < p2 < 1) or p1 == p2:
        raise ThawError(f"power: need two different rates strictly between 0 and 1, got {p1} and {p2}")
    za, zb = z(1 - alpha / 2), z(power)
    pbar = (p1 + p2) / 2
    n = (za * math.sqrt(2 * pbar * (1 - pbar)) + zb * math.sqrt(p1 * (1 - p1) + p2 * (1 - p2))) ** 2 / (p2 - p1) ** 2
    return math.ceil(n - 1e-9)


def smallest_gain_episodes(p: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest gain (points) above base rate p that n episodes per arm detect at this power."""
    lo, hi = 1e-6, 1 - p - 1e-6
    if hi <= lo or episodes_per_arm(p, p + hi, alpha, power) > n:
        return math.nan
    for _ in range(60):  # n(gain) falls as the gain grows: bisect
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if episodes_per_arm(p, p + mid, alpha, power) > n else (lo, mid)
    return 100 * hi


def runs_per_arm(sigma: float, gain: float, alpha: float = 0.05, power: float = 0.8) -> int:
    """Protocol runs per checkpoint to detect `gain` points between two means of runs with std sigma."""
    if gain <= 0:
        raise ThawError(f"power: the gain must be > 0 points, got {gain}")
    return max(2, math.ceil(2 * ((z(1 - alpha / 2) + z(power)) * sigma / gain) ** 2))


def smallest_gain_runs(sigma: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest gain (points) that n runs per arm, each with std sigma, resolve at this power."""
    return (z(1 - alpha / 2) + z(power)) * sigma * math.sqrt(2 / n)
