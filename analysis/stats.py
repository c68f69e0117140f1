"""Statistics for evaluation claims: paired and hierarchical bootstrap, variance components, power.

All rates are in percent points unless a name says otherwise (p: a proportion in [0, 1]).
Normal quantiles come from the standard library, so this needs numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import pandas as pd

from analysis import bootstrap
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
    pairs: int  # matched (eval seed, device slot) runs (per training seed, summed over seeds)
    tasks: int
    episodes: int  # matched episode pairs
    scenes: int = 0  # distinct initial states (task, episode) the pairs were played from
    seeds: int = 1  # training seeds resampled (1: the interval is about these checkpoints)
    exact: bool = True  # the exact bootstrap distribution (False: drawn, analysis.bootstrap.DRAWS)

    @property
    def level(self) -> str:
        return "method" if self.seeds > 1 else "these checkpoints"


KEYS = ["eval_seed", "device_slot", "task", "episode"]


def matched(a: pd.DataFrame, b: pd.DataFrame, keys: list[str] = KEYS) -> pd.DataFrame:
    """Episode pairs of A and B on the same keys: success_a, success_b, and the keys."""
    for name, frame in (("A", a), ("B", b)):
        missing = [k for k in (*keys, "success") if k not in frame.columns]
        if missing:
            raise ThawError(f"paired bootstrap: episodes of {name} lack column '{missing[0]}'")
    m = a[[*keys, "success"]].merge(b[[*keys, "success"]], on=keys, suffixes=("_a", "_b"))
    if m.empty:
        raise ThawError("paired bootstrap: the two checkpoints share no (seed, device, task, episode); "
                        "evaluate both under the same protocol")
    return m


def _task_strata(m: pd.DataFrame) -> list[bootstrap.Stratum]:
    d = m["success_b"].astype(int).to_numpy() - m["success_a"].astype(int).to_numpy()
    codes, _ = pd.factorize(m["task"], sort=True)
    return [bootstrap.strata(d[codes == t]) for t in range(codes.max() + 1)]


def scenes(frame: pd.DataFrame) -> int:
    """Distinct initial states: they depend on (suite, task, episode) alone, never on the eval
    seed or the device (harness.eval.episodes), so that many scenes stand behind the episodes."""
    cols = [c for c in ("suite", "task", "episode") if c in frame.columns]
    return int(frame[cols].drop_duplicates().shape[0]) if cols else 0


def paired_bootstrap(a: pd.DataFrame, b: pd.DataFrame, n_boot: int = bootstrap.DRAWS, confidence: float = 0.95,
                     seed: int = 0) -> PairedDiff:
    """CI of checkpoint B minus A evaluated on the same seeds and devices ("these checkpoints").

    `a` and `b`: episode rows with eval_seed, device_slot, task, episode, success. Episodes are
    matched on (eval_seed, device_slot, task, episode): the same seed gives both checkpoints the
    same initial states, which is what makes the difference paired. Matched episode pairs are
    resampled within each task (stratified), so every bootstrap draw keeps the task mix, and the
    statistic is the mean over tasks of the per-task difference (the paper's aggregation). The
    bootstrap distribution is exact (analysis.bootstrap); `n_boot` and `seed` only matter where
    it has to be drawn.
    """
    m = matched(a, b)
    st = _task_strata(m)
    dist = bootstrap.distribution([st], draws=n_boot, seed=seed)
    lo, hi = dist.quantiles(confidence)
    pairs = m[["eval_seed", "device_slot"]].drop_duplicates().shape[0]
    return PairedDiff(100.0 * float(np.mean([s.mean for s in st])), lo, hi, dist.se, confidence, pairs, len(st),
                      len(m), scenes=scenes(m), exact=dist.exact)


def method_bootstrap(a: pd.DataFrame, b: pd.DataFrame, seed_col: str = "train_seed", n_boot: int = bootstrap.DRAWS,
                     confidence: float = 0.95, seed: int = 0) -> PairedDiff:
    """CI of method B minus method A over training seeds, then matched episodes (hierarchical).

    A method's claim is about what training it again would give, so its interval resamples the
    training seeds (with replacement; seed s of A is paired with seed s of B, the two runs one
    seed of the study made), then the matched episode pairs within each drawn seed's tasks. The
    statistic is the mean over seeds of each seed's paired difference. The percentile interval is
    the expanded one (analysis.bootstrap), because a few resampled seeds understate their spread.
    With one shared training seed this is `paired_bootstrap`: about those two checkpoints only.
    """
    keys = [seed_col, *KEYS]
    m = matched(a, b, keys)
    per_seed = [_task_strata(g) for _, g in m.groupby(seed_col, sort=True)]
    tasks = {len(s) for s in per_seed}
    dist = bootstrap.distribution(per_seed, draws=n_boot, seed=seed)
    lo, hi = dist.quantiles(confidence, expand=len(per_seed))  # small-S correction (bootstrap.quantiles)
    diff = 100.0 * float(np.mean([np.mean([s.mean for s in st]) for st in per_seed]))
    pairs = m[[seed_col, "eval_seed", "device_slot"]].drop_duplicates().shape[0]
    return PairedDiff(diff, lo, hi, dist.se, confidence, pairs, max(tasks), len(m), scenes=scenes(m),
                      seeds=len(per_seed), exact=dist.exact)


def seed_differences(a: pd.DataFrame, b: pd.DataFrame, seed_col: str = "train_seed") -> list[float]:
    """Each training seed's paired difference B - A in points (the mean over tasks of the per-task
    difference on its matched episodes): the values whose spread the method interval is made of."""
    m = matched(a, b, [seed_col, *KEYS])
    groups = sorted(m.groupby(seed_col), key=lambda kg: _seed_order(kg[0]))
    return [100.0 * float(np.mean([s.mean for s in _task_strata(g)])) for _, g in groups]


def _seed_order(seed) -> tuple:
    """Training seeds in numeric order where they are numbers ("2" before "10"), else as text."""
    text = str(seed)
    return (0, int(text), "") if text.isdigit() else (1, 0, text)


def episode_variance(a: pd.DataFrame, b: pd.DataFrame, seed_col: str = "train_seed") -> float:
    """The mean over training seeds of the variance (points^2) that resampling a seed's matched
    episodes gives its paired difference: the method interval's second level, sum over tasks of
    var(d) / (n T^2) per seed."""
    m = matched(a, b, [seed_col, *KEYS])
    per_seed = []
    for _, g in m.groupby(seed_col, sort=True):
        st = _task_strata(g)
        per_seed.append(1e4 * sum(((s.plus + s.minus) / s.n - s.mean ** 2) / s.n for s in st) / len(st) ** 2)
    return float(np.mean(per_seed)) if per_seed else 0.0


def method_half_width(sd: float, seeds: int, within: float = 0.0, confidence: float = 0.95) -> float:
    """The method interval's projected half-width (points) with `seeds` training seeds per arm whose
    paired differences spread with sd `sd`, each seed's episodes resampled with variance `within`
    (episode_variance): the bootstrap's variance of the mean is ((S-1)/S s^2 + w) / S, and the
    expanded percentile interval (bootstrap.quantiles) multiplies its sd by sqrt(S/(S-1)) t(S-1)."""
    q = 1 - (1 - confidence) / 2
    S = seeds
    return bootstrap.t_quantile(q, S - 1) * np.sqrt((np.asarray(sd) ** 2 + within * S / (S - 1)) / S)  # arrays too


def seeds_for_half_width(diffs: list[float], target: float, within: float = 0.0, confidence: float = 0.95,
                         most: int = 10_000) -> int | None:
    """Training seeds per arm that bring the method interval's half-width to `target` points at the
    spread of `diffs` (seed_differences), each seed evaluated on as many episodes as these were
    (their resampling variance `within`, episode_variance): the smallest S whose
    method_half_width is <= target. None with fewer than 2 seeds, or beyond `most`."""
    if len(diffs) < 2:
        return None
    sd = float(np.std(diffs, ddof=1))
    for n in range(2, most + 1):
        if method_half_width(sd, n, within, confidence) <= target:
            return n
    return None


def assured_seeds(diffs: list[float], target: float, within: float = 0.0, chance: float = 0.8,
                  confidence: float = 0.95, most: int = 200, draws: int = 20_000, seed: int = 0) -> int | None:
    """Training seeds per arm for a study that keeps these seeds' `diffs` and adds more: the smallest
    S whose method_half_width is <= target with probability >= `chance` when the S - k new seeds'
    differences are drawn normal with these seeds' mean and sd (a projection at the observed sd alone,
    seeds_for_half_width, meets the target only about half the time). None with fewer than 2 seeds,
    or beyond `most`."""
    if len(diffs) < 2:
        return None
    known = np.asarray(diffs, dtype=float)
    rng = np.random.default_rng(seed)
    for n in range(len(known), most + 1):
        new = rng.normal(known.mean(), known.std(ddof=1), size=(draws, n - len(known)))
        sd = np.concatenate([np.broadcast_to(known, (draws, len(known))), new], axis=1).std(axis=1, ddof=1)
        half = method_half_width(sd, n, within, confidence)
        if float((half <= target).mean()) >= chance:
            return n
    return None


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


@dataclass(frozen=True)
class OutcomeComponents:
    """Variance of one episode's outcome (points^2: 1e4 x the variance of a 0/1 success) split by
    what differs between episodes: the scene (task and initial state), the training seed, their
    interaction (a seed that is good on some scenes and bad on others), and policy noise (the
    eval seed's sampling, and the device, replaying one scene with one checkpoint).

    From the balanced crossed design seeds x scenes with E replicates per cell, by expected mean
    squares: noise = MS_E, seed x scene = (MS_SC - MS_E) / E, seed = (MS_S - MS_SC) / (C E),
    scene = (MS_C - MS_SC) / (S E); negatives clipped to 0. One seed: seed terms are None."""

    scene: float
    seed: float | None
    seed_scene: float | None
    noise: float
    total: float
    seeds: int
    scenes: int
    replicates: int


def outcome_components(episodes: pd.DataFrame, seed_col: str = "train_seed",
                       rep_cols: tuple[str, ...] = ("eval_seed", "device_slot")) -> OutcomeComponents:
    """`episodes`: rows with success, suite/task/episode (the scene), `rep_cols` and, for several
    training seeds, `seed_col`. Every (seed, scene) must be replayed by the same replicates."""
    scene_cols = [c for c in ("suite", "task", "episode") if c in episodes.columns]
    frame = episodes.assign(_seed=episodes[seed_col].astype(str) if seed_col in episodes else "0")
    frame = frame.assign(_scene=frame[scene_cols].astype(str).agg("/".join, axis=1),
                         _rep=frame[list(rep_cols)].astype(str).agg("/".join, axis=1))
    cube = frame.pivot_table(index=["_seed", "_scene"], columns="_rep", values="success", aggfunc="mean")
    S, C, E = frame["_seed"].nunique(), frame["_scene"].nunique(), cube.shape[1]
    if cube.isna().any().any() or len(cube) != S * C or E < 2 or C < 2:
        raise ThawError("outcome variance split needs every scene replayed by every eval run (>= 2 runs, "
                        f">= 2 scenes) for every training seed; got {S} seeds, {C} scenes, {E} runs, "
                        f"{int(cube.isna().sum().sum())} missing cells")
    y = 100.0 * cube.to_numpy(dtype=float).reshape(S, C, E)
    grand = y.mean()
    cell = y.mean(axis=2)
    ss_e = ((y - cell[..., None]) ** 2).sum()
    ms_e = ss_e / (S * C * (E - 1))
    ss_c = S * E * ((cell.mean(axis=0) - grand) ** 2).sum()
    ms_c = ss_c / (C - 1)
    total = float(np.var(y, ddof=1))
    if S == 1:
        return OutcomeComponents(max((ms_c - ms_e) / E, 0.0), None, None, ms_e, total, 1, C, E)
    ss_s = C * E * ((cell.mean(axis=1) - grand) ** 2).sum()
    ss_sc = E * ((cell - cell.mean(axis=1, keepdims=True) - cell.mean(axis=0, keepdims=True) + grand) ** 2).sum()
    ms_s, ms_sc = ss_s / (S - 1), ss_sc / ((S - 1) * (C - 1))
    return OutcomeComponents(scene=max((ms_c - ms_sc) / (S * E), 0.0), seed=max((ms_s - ms_sc) / (C * E), 0.0),
                             seed_scene=max((ms_sc - ms_e) / E, 0.0), noise=ms_e, total=total, seeds=S, scenes=C,
                             replicates=E)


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
