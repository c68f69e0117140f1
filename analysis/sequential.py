"""An anytime-valid confidence sequence for a paired success-rate difference.

A comparison that looks at its interval after every round of matched episodes and stops once
the interval excludes 0 would, with a fixed-n interval, declare a difference far more often than
its 5%: each look is another chance. A confidence sequence holds at every look at once:
P(the true difference ever leaves it) <= alpha, however often it is read and whenever the
evaluation stops, so stopping early costs no error rate.

This one is the hedged betting confidence sequence (Waudby-Smith and Ramdas, 2023, JRSS-B): the
paired difference d in [-1, 1] is mapped to y = (d + 1) / 2 in [0, 1]; for every candidate mean
m a gambler bets a predictable fraction lambda_i on y_i > m and on y_i < m, starting from
capital 1; under the true mean both capitals are nonnegative martingales, so by Ville's
inequality their average crosses 1/alpha with probability at most alpha. The sequence is the
set of m whose capital stayed below 1/alpha (a running intersection, so it only narrows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.errors import ThawError

GRID = 2001  # candidate means on [0, 1]: a 0.1-point resolution in the difference


@dataclass(frozen=True)
class Sequence:
    low: float   # points, on the difference B - A
    high: float
    n: int       # matched pairs seen
    mean: float  # points

    @property
    def width(self) -> float:
        return self.high - self.low


class BettingCS:
    """Feed matched-pair differences (-1, 0, +1) in any batches; read the sequence after each."""

    def __init__(self, alpha: float = 0.05, grid: int = GRID, cap: float = 0.5):
        if not 0 < alpha < 1:
            raise ThawError(f"confidence sequence: alpha must be in (0, 1), got {alpha}")
        self.alpha, self.cap = alpha, cap
        self.m = np.linspace(0.0, 1.0, grid)
        self.log_up = np.zeros(grid)    # log capital of the bets on y > m
        self.log_down = np.zeros(grid)  # ... on y < m
        self.alive = np.ones(grid, bool)
        self.n, self.total, self.sq = 0, 0.0, 0.25  # sq: the running variance estimate's numerator, primed

    def update(self, diffs) -> Sequence:
        d = np.asarray(diffs, dtype=float).reshape(-1)
        if d.size and not ((d >= -1) & (d <= 1)).all():
            raise ThawError(f"confidence sequence: a paired difference must be in [-1, 1], got {d[(d < -1) | (d > 1)][0]}")
        if not d.size:
            return self.sequence()
        y = (d + 1) / 2
        # the bet sizes are predictable (from the pairs before each one), so the batch's can be
        # computed first and its capital updates applied to the whole grid at once
        lam = np.empty(y.size)
        for j, yj in enumerate(y):
            i = self.n + j + 1
            var = self.sq / i
            lam[j] = math.sqrt(2 * math.log(2 / self.alpha) / (var * i * math.log(i + 1)))
            mu = (0.5 + self.total) / i
            self.total += yj
            self.sq += (yj - mu) ** 2
        self.n += y.size
        gap = y[:, None] - self.m[None, :]
        up = np.minimum(lam[:, None], self.cap / np.maximum(self.m, 1e-12)[None, :])
        down = np.minimum(lam[:, None], self.cap / np.maximum(1 - self.m, 1e-12)[None, :])
        log_up = self.log_up + np.cumsum(np.log1p(up * gap), axis=0)
        log_down = self.log_down + np.cumsum(np.log1p(-down * gap), axis=0)
        # the hedged capital (mean of the two bets' capitals) after every pair: a candidate
        # crossing 1/alpha at any of them is out for good
        hedged = np.logaddexp(log_up, log_down) - math.log(2)
        self.alive &= (hedged < math.log(1 / self.alpha)).all(axis=0)
        self.log_up, self.log_down = log_up[-1], log_down[-1]
        return self.sequence()

    def sequence(self) -> Sequence:
        mean = 100 * (2 * self.total / self.n - 1) if self.n else 0.0
        if not self.alive.any():  # cannot happen at the true mean but for the grid's resolution
            return Sequence(mean, mean, self.n, mean)
        inside = self.m[self.alive]
        return Sequence(100 * (2 * inside[0] - 1), 100 * (2 * inside[-1] - 1), self.n, mean)


@dataclass(frozen=True)
class Stop:
    reason: str  # "excludes 0", "narrow", "cap"
    sequence: Sequence
    rounds: int


def run_rounds(rounds, alpha: float = 0.05, width: float | None = None, cap: int | None = None) -> Stop:
    """Feed `rounds` (each an array of matched-pair differences) until the sequence excludes 0, is
    narrower than `width` points, or `cap` pairs have been seen (or the rounds run out)."""
    cs = BettingCS(alpha)
    seq, k = None, 0
    for k, diffs in enumerate(rounds, start=1):
        seq = cs.update(diffs)
        if seq.low > 0 or seq.high < 0:
            return Stop("excludes 0", seq, k)
        if width is not None and seq.width <= width:
            return Stop("narrow", seq, k)
        if cap is not None and seq.n >= cap:
            return Stop("cap", seq, k)
    if seq is None:
        raise ThawError("sequential comparison: no rounds to evaluate")
    return Stop("cap", seq, k)


def fixed_pairs(delta: float, discordance: float, power: float, alpha: float = 0.05) -> int:
    """Matched pairs a fixed-size paired z-test needs for `power` at a true difference `delta`
    (a proportion) when a fraction `discordance` of pairs differ in outcome (var d = q - delta^2)."""
    from statistics import NormalDist

    z = NormalDist().inv_cdf
    return math.ceil((z(1 - alpha / 2) + z(power)) ** 2 * (discordance - delta ** 2) / delta ** 2)


def benchmark(delta: float = 0.10, base: float = 0.5, scene_sd: float = 1.0, round_pairs: int = 20,
              cap: int = 900, sims: int = 300, seed: int = 0) -> dict:
    """Sequential vs fixed-size at a true `delta`: mean pairs the sequential comparison used, its
    resolution rate by the cap, and the pairs a fixed design of that power needs. Scenes share a
    difficulty (logit offset with std `scene_sd`) that both policies face, as matched episodes do."""
    rng = np.random.default_rng(seed)
    used, resolved, discord = [], 0, []
    scenes = rng.normal(0, scene_sd, 20000)

    def rate(logit):  # the success rate over scenes of a policy with this logit
        return float(np.mean(1 / (1 + np.exp(-(logit + scenes)))))

    pa_logit, lo, hi = 0.0, -10.0, 10.0
    for _ in range(60):  # logits whose rates over scenes are base and base + delta
        pa_logit = (lo + hi) / 2
        lo, hi = (pa_logit, hi) if rate(pa_logit) < base else (lo, pa_logit)
    lo, hi = pa_logit, 10.0
    for _ in range(60):
        pb_logit = (lo + hi) / 2
        lo, hi = (pb_logit, hi) if rate(pb_logit) < base + delta else (lo, pb_logit)
    for _ in range(sims):
        s = rng.normal(0, scene_sd, cap)
        u = rng.random((2, cap))
        a = u[0] < 1 / (1 + np.exp(-(pa_logit + s)))
        b = u[1] < 1 / (1 + np.exp(-(pb_logit + s)))
        d = b.astype(int) - a.astype(int)
        discord.append(float((d != 0).mean()))
        stop = run_rounds((d[i:i + round_pairs] for i in range(0, cap, round_pairs)), cap=cap)
        used.append(stop.sequence.n)
        resolved += stop.reason == "excludes 0" and stop.sequence.low > 0
    power = resolved / sims
    effect = rate(pb_logit) - rate(pa_logit)
    q = float(np.mean(discord))
    return {"delta": effect, "mean_pairs": float(np.mean(used)), "power": power, "cap": cap, "sims": sims,
            "fixed_pairs": fixed_pairs(effect, q, min(max(power, 0.5), 0.999)),
            "fixed_pairs_80": fixed_pairs(effect, q, 0.8)}
