"""The anytime-valid confidence sequence: its error rate with a look after every round, its
coverage when a difference exists, its stopping reasons, and its saving against a fixed design."""

import numpy as np
import pytest

from analysis import sequential as analysis_sequential
from analysis.sequential import benchmark, fixed_pairs
from harness.errors import ThawError
from harness.sequential import BettingCS, run_rounds, stop_reason


def _rounds(d, size):
    return (d[i:i + size] for i in range(0, len(d), size))


def test_peeking_after_every_round_keeps_false_resolutions_under_alpha():
    """1,000 comparisons of two equal policies, the interval read after every 10 pairs up to 400:
    the sequence excludes 0 in at most 5% of them; a fixed-n normal interval read the same way
    declares a difference far more often. (Whether 0 is excluded depends only on the bet at the
    candidate 0, so a three-point grid gives the same answer as the full one, 100x cheaper.)"""
    rng = np.random.default_rng(0)
    sims, cap = 1000, 400
    false = naive = 0
    for _ in range(sims):
        d = rng.choice([-1, 0, 1], size=cap, p=[0.2, 0.6, 0.2])
        cs = BettingCS(0.05, grid=3)
        hit = False
        for chunk in _rounds(d, 10):
            seq = cs.update(chunk)
            if stop_reason(seq) == "excludes 0":  # the rule `thaw eval --compare` stops on
                hit = True
                break
        false += hit
        n = np.arange(10, cap + 1, 10)
        csum = np.cumsum(d)[n - 1]
        csq = np.cumsum(d.astype(float) ** 2)[n - 1]
        sd = np.sqrt(np.maximum(csq / n - (csum / n) ** 2, 1e-12))
        naive += bool((np.abs(csum / n) > 1.96 * sd / np.sqrt(n)).any())
    print(f"false resolutions over {sims} null comparisons, peeking every round: confidence sequence "
          f"{false / sims:.3f}, fixed-n interval {naive / sims:.3f}")
    assert false / sims <= 0.05
    assert naive / sims > 0.15


def test_analysis_reads_the_harness_sequence_not_a_copy():
    assert analysis_sequential.BettingCS is BettingCS and analysis_sequential.run_rounds is run_rounds


def test_grid_and_three_point_grid_agree_on_excluding_zero():
    rng = np.random.default_rng(1)
    for p in ([0.2, 0.6, 0.2], [0.1, 0.6, 0.3]):
        d = rng.choice([-1, 0, 1], size=300, p=p)
        fine, coarse = BettingCS(), BettingCS(grid=3)
        for chunk in _rounds(d, 25):
            a, b = fine.update(chunk), coarse.update(chunk)
            assert (a.low > 0 or a.high < 0) == (b.low > 0 or b.high < 0)


def test_a_real_difference_resolves_and_is_covered():
    rng = np.random.default_rng(2)
    d = rng.choice([-1, 0, 1], size=3000, p=[0.1, 0.6, 0.3])  # true difference +20 points
    stop = run_rounds(_rounds(d, 20))
    assert stop.reason == "excludes 0" and stop.sequence.low > 0 and stop.sequence.n < 3000
    cs = BettingCS()
    for chunk in _rounds(d, 100):
        seq = cs.update(chunk)
        assert seq.low <= 20.0 <= seq.high  # narrows around the truth
    assert seq.width < 10
    # one batch or many: the same sequence (the bets are predictable, not batch-dependent)
    whole = BettingCS().update(d)
    assert (whole.low, whole.high) == (seq.low, seq.high)


def test_stop_reasons():
    rng = np.random.default_rng(3)
    null = rng.choice([-1, 0, 1], size=2000, p=[0.25, 0.5, 0.25])
    assert run_rounds(_rounds(null, 50), cap=200).reason == "cap"
    narrow = run_rounds(_rounds(null, 50), width=30.0)
    assert narrow.reason == "narrow" and narrow.sequence.width <= 30.0
    with pytest.raises(ThawError, match=r"must be in \[-1, 1\]"):
        BettingCS().update([2])
    with pytest.raises(ThawError, match="no rounds"):
        run_rounds([])


def test_fixed_design_size_known_value():
    # delta 0.1, 30% discordant pairs, 80% power: (1.96 + 0.8416)^2 * (0.3 - 0.01) / 0.01 = 227.6
    assert fixed_pairs(0.1, 0.3, 0.8) == 228


@pytest.mark.slow
def test_benchmark_sequential_against_fixed_design():
    """At the difference a design is sized for, anytime validity costs pairs; the saving comes when
    the true difference is larger than that (or absent: see the cap), since the sequence stops as
    soon as the answer is known while a fixed design spends its whole budget."""
    at10 = benchmark(delta=0.10, sims=300)
    fixed = at10["fixed_pairs"]  # the fixed design with the sequential design's power at 10 points
    print(f"true difference 10 points: sequential used {at10['mean_pairs']:.0f} matched pairs on average "
          f"(resolved {100 * at10['power']:.0f}% by the cap of {at10['cap']}); a fixed design of that power "
          f"needs {fixed} pairs")
    at20 = benchmark(delta=0.20, sims=300)
    print(f"true difference 20 points: sequential used {at20['mean_pairs']:.0f} matched pairs on average "
          f"(resolved {100 * at20['power']:.0f}%); the fixed design sized for 10 points still spends {fixed}")
    assert 0.7 < at10["power"] and at20["power"] > 0.99 and at20["mean_pairs"] < 0.6 * fixed


def test_bench_sequential_prints_the_design_table(capsys):
    from harness.cli import main

    assert main(["bench", "sequential", "--sims", "4", "--cap", "200", "--delta", "30", "40"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith("| true difference | sequential: mean pairs used")
    assert out[3].startswith("| 30 points |") and "sized for 30 points" in out[4]
