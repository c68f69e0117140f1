"""Statistics against known values: the Fleiss sample size, a hand-computed ANOVA, a bootstrap CI
against its normal approximation, and the Wilson interval."""

import math

import numpy as np
import pandas as pd
import pytest

from analysis import stats
from analysis.trials import wilson
from harness.errors import ThawError


def test_two_proportion_sample_size_textbook():
    # Fleiss (no continuity correction): 50% vs 60%, alpha 0.05 two-sided, power 0.8 -> 388 per arm
    assert stats.episodes_per_arm(0.5, 0.6) == 388
    # the example: 50% -> 53% needs about 4,000 episodes per arm (4,356)
    assert stats.episodes_per_arm(0.50, 0.53) == 4356
    # smallest gain inverts it
    assert stats.smallest_gain_episodes(0.5, 388) == pytest.approx(10.0, abs=0.05)


def test_runs_and_smallest_gain_invert_each_other():
    sigma = 2.0
    n = stats.runs_per_arm(sigma, gain=4.0)
    assert n == math.ceil(2 * ((1.959964 + 0.841621) * 2.0 / 4.0) ** 2) == 4
    assert stats.smallest_gain_runs(sigma, n) <= 4.0 < stats.smallest_gain_runs(sigma, n - 1)


def test_variance_components_by_hand():
    # seeds x devices [[50, 54], [52, 57]]: MS_seed 6.25, MS_dev 20.25, MS_res 0.25
    runs = pd.DataFrame({"eval_seed": [0, 0, 1, 1], "device_slot": ["a", "b", "a", "b"],
                         "avg": [50.0, 54.0, 52.0, 57.0]})
    c = stats.variance_components(runs, episodes=500)
    assert c.seed == pytest.approx(3.0) and c.device == pytest.approx(10.0) and c.residual == pytest.approx(0.25)
    assert c.total == pytest.approx(np.var([50, 54, 52, 57], ddof=1))
    assert c.binomial == pytest.approx(1e4 * 0.5325 * 0.4675 / 500)
    with pytest.raises(ThawError, match="every eval seed on every device slot"):
        stats.variance_components(runs.iloc[:3])


def _episodes(rates, n, seed):
    rng = np.random.default_rng(seed)
    rows = []
    for t, p in enumerate(rates):
        ok = rng.random(n) < p
        rows += [{"eval_seed": e % 2, "device_slot": "a", "task": f"t{t}", "episode": e, "success": bool(s)}
                 for e, s in enumerate(ok)]
    return pd.DataFrame(rows)


def test_bootstrap_ci_matches_normal_approximation_at_large_n():
    rates_a = [0.4, 0.5, 0.6, 0.7]
    a = _episodes(rates_a, 4000, seed=1)
    b = _episodes([r + 0.05 for r in rates_a], 4000, seed=2)
    res = stats.paired_bootstrap(a, b, n_boot=1500, seed=0)
    m = a.merge(b, on=["eval_seed", "device_slot", "task", "episode"])
    d = m["success_y"].astype(float) - m["success_x"].astype(float)
    per_task = d.groupby(m["task"])
    se = 100 * math.sqrt((per_task.var(ddof=0) / per_task.size()).sum()) / per_task.ngroups
    assert res.diff == pytest.approx(100 * per_task.mean().mean())
    assert res.se == pytest.approx(se, rel=0.08)
    half = 1.959964 * se
    assert res.low == pytest.approx(res.diff - half, abs=0.1 * half)
    assert res.high == pytest.approx(res.diff + half, abs=0.1 * half)
    assert res.low < 5.0 < res.high and res.tasks == 4 and res.pairs == 2


def test_bootstrap_needs_shared_episodes():
    a = _episodes([0.5], 10, 0)
    b = a.assign(eval_seed=a["eval_seed"] + 7)
    with pytest.raises(ThawError, match="share no"):
        stats.paired_bootstrap(a, b)


def test_wilson_known_values():
    # 28/30 (the paper's fruit task): Wilson 95% interval (0.787, 0.982)
    lo, hi = wilson(28, 30)
    assert (round(lo, 3), round(hi, 3)) == (0.787, 0.982)
    # 0/10: (0, 0.2775), the rule-of-three-like upper bound a plain Wald interval misses
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(10, 10)[1] == pytest.approx(1.0)
