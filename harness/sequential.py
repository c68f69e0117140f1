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

`thaw eval --compare` runs it on matched episodes (harness.eval.compare); numpy only, so it is
also what analysis.sequential's simulations exercise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.errors import ThawError

GRID = 2001  # candidate means on [0, 1]: a 0.1-point resolution in the difference
# how records and reports name the sequential method
METHOD = "hedged betting confidence sequence (Waudby-Smith and Ramdas 2023), anytime-valid"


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


def stop_reason(seq: Sequence, width: float | None = None, cap: int | None = None) -> str | None:
    """Why a comparison reading `seq` stops now, or None to go on: the sequence excludes 0, it is
    at most `width` points wide, or `cap` pairs have been seen."""
    if seq.low > 0 or seq.high < 0:
        return "excludes 0"
    if width is not None and seq.width <= width:
        return "narrow"
    if cap is not None and seq.n >= cap:
        return "cap"
    return None


def run_rounds(rounds, alpha: float = 0.05, width: float | None = None, cap: int | None = None) -> Stop:
    """Feed `rounds` (each an array of matched-pair differences) until the sequence excludes 0, is
    narrower than `width` points, or `cap` pairs have been seen (or the rounds run out)."""
    cs = BettingCS(alpha)
    seq, k = None, 0
    for k, diffs in enumerate(rounds, start=1):
        seq = cs.update(diffs)
        reason = stop_reason(seq, width, cap)
        if reason:
            return Stop(reason, seq, k)
    if seq is None:
        raise ThawError("sequential comparison: no rounds to evaluate")
    return Stop("cap", seq, k)
