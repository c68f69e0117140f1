"""The bootstrap distribution of a paired success-rate difference, computed exactly.

A paired episode difference d = success_B - success_A takes the values -1, 0 and +1, so a
resampled task mean is (n_plus - n_minus) / n: an integer on a lattice. The statistic of a
comparison is a weighted sum of such integers, so its bootstrap distribution lives on a lattice
too, and its characteristic function is a product of trinomial powers. A discrete Fourier
transform of that product is the exact bootstrap distribution: the bounds are the ones infinitely many draws
would give, and no seed moves them (with 2,000 draws a bound on a 2-point grid moved by a full
grid step from seed to seed).

Two levels are handled by the same arithmetic. The episode-only ("these checkpoints") statistic
is the mean over tasks of the per-task mean difference, resampling matched pairs within each
task. The method statistic resamples training seeds (pairs of runs, one per arm, trained with the
same seed) with replacement, then matched pairs within each drawn seed's tasks; every drawn slot
picks a seed uniformly and resamples it afresh, so the statistic is a sum of S independent copies
of a mixture, and its characteristic function is (mean over seeds of phi_s)^S.

Where unequal episode counts make the common lattice too fine to hold in memory, the
distribution is drawn instead (DRAWS resamples, which keep the bounds within about 0.1 point
on the grids of the paper's protocol).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

MAX_LATTICE = 1 << 22  # lattice points an exact distribution may use (complex128: 64 MiB)
DRAWS = 200_000


@dataclass(frozen=True)
class Stratum:
    """The matched pairs of one task (of one training seed): counts of d = -1, 0, +1."""

    minus: int
    zero: int
    plus: int

    @property
    def n(self) -> int:
        return self.minus + self.zero + self.plus

    @property
    def mean(self) -> float:
        return (self.plus - self.minus) / self.n


def strata(d: np.ndarray) -> Stratum:
    d = np.asarray(d)
    return Stratum(int((d < 0).sum()), int((d == 0).sum()), int((d > 0).sum()))


@dataclass(frozen=True)
class Distribution:
    values: np.ndarray  # points, sorted
    probs: np.ndarray   # same length, sums to 1 (exact) or empirical frequencies (drawn)
    exact: bool

    def quantiles(self, confidence: float, expand: int | None = None) -> tuple[float, float]:
        """Percentile bounds: the smallest values whose CDF reaches alpha/2 and 1 - alpha/2.

        `expand`: the number of top-level units resampled (training seeds). A percentile interval
        over a handful of resampled units is too narrow (it behaves like z * s * sqrt((n-1)/n)
        where t_{n-1} * s is needed); the expanded percentile interval (Hesterberg, 2015) takes
        the quantiles at alpha' with z_{alpha'/2} = sqrt(n / (n - 1)) * t_{alpha/2, n-1}."""
        alpha = 1 - confidence
        if expand is not None and expand >= 2:
            zq = math.sqrt(expand / (expand - 1)) * t_quantile(1 - alpha / 2, expand - 1)
            # below 1e-6 the tails are FFT round-off, not probability: the bounds are then the
            # distribution's practical extremes, which is what two seeds say about a method
            alpha = max(2 * (1 - NormalDist().cdf(zq)), 1e-6)
        cdf = np.cumsum(self.probs)
        tol = 1e-9  # FFT round-off must not step a bound past a lattice point it sits on
        lo = self.values[min(np.searchsorted(cdf, alpha / 2 - tol), len(cdf) - 1)]
        hi = self.values[min(np.searchsorted(cdf, 1 - alpha / 2 - tol), len(cdf) - 1)]
        return float(lo), float(hi)

    @property
    def se(self) -> float:
        mean = float((self.values * self.probs).sum())
        return math.sqrt(max(float((self.probs * (self.values - mean) ** 2).sum()), 0.0))


def _unit(seeds: list[list[Stratum]]) -> int:
    """The lattice unit U: every seed's statistic times U is an integer."""
    unit = 1
    for tasks in seeds:
        for s in tasks:
            unit = math.lcm(unit, len(tasks) * s.n)
    return unit


def _phi(tasks: list[Stratum], unit: int, omega: np.ndarray) -> np.ndarray:
    # tasks with the same counts share one factor: raise it once (most of the cost is the powers)
    power = Counter((s.minus, s.zero, s.plus, unit // (len(tasks) * s.n)) for s in tasks)
    out = np.ones_like(omega, dtype=np.complex128)
    for (minus, zero, plus, step), k in power.items():
        n = minus + zero + plus
        w = np.exp(1j * omega * step)
        out *= ((minus * np.conj(w) + zero + plus * w) / n) ** (n * k)
    return out


def distribution(seeds: list[list[Stratum]], draws: int = DRAWS, seed: int = 0) -> Distribution:
    """Bootstrap distribution (points) of the mean over S resampled seeds of the mean over tasks of
    the resampled per-task mean difference. One seed: the episode-only bootstrap."""
    S = len(seeds)
    unit = _unit(seeds)
    half = S * unit  # |statistic| * S * unit <= S * unit
    size = 2 * half + 1
    if size <= MAX_LATTICE:
        omega = 2 * np.pi * np.arange(size) / size
        mix = sum(_phi(tasks, unit, omega) for tasks in seeds) / S
        # fft(phi)[k] / size = P(value = k mod size): the characteristic function's inverse
        pmf = np.roll(np.fft.fft(mix ** S).real / size, half)  # index 0 is value -half
        pmf[pmf < 0] = 0.0
        keep = pmf > 1e-15
        values = (np.arange(-half, half + 1)[keep]) * 100.0 / (S * unit)
        probs = pmf[keep] / pmf[keep].sum()
        return Distribution(values, probs, exact=True)
    return _drawn(seeds, draws, seed)


def _drawn(seeds: list[list[Stratum]], draws: int, seed: int) -> Distribution:
    rng = np.random.default_rng(seed)
    S = len(seeds)
    pick = rng.integers(0, S, size=(draws, S))
    total = np.zeros(draws)
    for i, tasks in enumerate(seeds):
        for s in tasks:
            counts = rng.multinomial(s.n, [s.minus / s.n, s.zero / s.n, s.plus / s.n], size=(draws, S))
            per_slot = (counts[..., 2] - counts[..., 0]) / (s.n * len(tasks))
            total += (per_slot * (pick == i)).sum(axis=1)
    values, counts = np.unique(np.round(total * 100.0 / S, 9), return_counts=True)
    return Distribution(values, counts / draws, exact=False)


def t_quantile(q: float, df: int) -> float:
    """Student-t quantile (q > 0.5) by bisection on its CDF, integrated numerically (numpy only)."""
    if df == 1:
        return math.tan(math.pi * (q - 0.5))
    if df == 2:
        return (2 * q - 1) * math.sqrt(2 / (4 * q * (1 - q)))
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)

    def cdf(x: float) -> float:  # 0.5 + integral of the density over [0, x] (Simpson, 2,000 panels)
        t = np.linspace(0.0, x, 2001)
        f = c * (1 + t * t / df) ** (-(df + 1) / 2)
        return 0.5 + (x / 6000) * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())

    lo, hi = 0.0, 1.0
    while cdf(hi) < q:
        hi *= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if cdf(mid) < q else (lo, mid)
    return (lo + hi) / 2
