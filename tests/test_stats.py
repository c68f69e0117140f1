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


# --- pairing, stability and the method interval ----------------------------------------------

def _correlated(n=60, tasks=3, flip=0.1, seed=0):
    """Two arms on shared scenes: each scene has a difficulty both arms face (common random
    numbers), and B differs from A on about `flip` of the episodes, so the arms correlate."""
    rng = np.random.default_rng(seed)
    rows_a, rows_b = [], []
    for t in range(tasks):
        u = rng.random(n)
        a = u < 0.5
        b = np.where(rng.random(n) < flip, ~a, a)
        for e in range(n):
            key = {"eval_seed": e % 2, "device_slot": "a", "task": f"t{t}", "episode": e}
            rows_a.append({**key, "success": bool(a[e])})
            rows_b.append({**key, "success": bool(b[e])})
    return pd.DataFrame(rows_a), pd.DataFrame(rows_b)


def test_identical_arms_give_a_zero_width_interval():
    a = _episodes([0.3, 0.5, 0.8], 40, seed=3)
    res = stats.paired_bootstrap(a, a.copy())
    assert (res.diff, res.low, res.high, res.se) == (0.0, 0.0, 0.0, 0.0)
    # rows in another order are still matched by key, not by position
    res = stats.paired_bootstrap(a, a.sample(frac=1.0, random_state=1))
    assert (res.low, res.high) == (0.0, 0.0)
    m = stats.method_bootstrap(a.assign(train_seed=a["episode"] % 3), a.assign(train_seed=a["episode"] % 3))
    assert (m.low, m.high, m.seeds) == (0.0, 0.0, 3)


def test_paired_interval_is_narrower_than_unpaired_on_correlated_arms():
    a, b = _correlated()
    paired = stats.paired_bootstrap(a, b)
    # the same episodes with B's outcomes given to other episodes of its task: pairing broken
    rng = np.random.default_rng(5)
    shuffled = b.copy()
    for _, idx in b.groupby("task").groups.items():
        shuffled.loc[idx, "success"] = rng.permutation(b.loc[idx, "success"].to_numpy())
    unpaired = stats.paired_bootstrap(a, shuffled)
    print(f"paired width {paired.high - paired.low:.2f}, unpaired {unpaired.high - unpaired.low:.2f}")
    assert paired.high - paired.low < 0.6 * (unpaired.high - unpaired.low)
    # the matched difference's variance is P(d != 0) - mean^2 per task: the exact se follows it
    m = a.merge(b, on=["eval_seed", "device_slot", "task", "episode"])
    d = m["success_y"].astype(int) - m["success_x"].astype(int)
    g = d.groupby(m["task"])
    se = 100 * math.sqrt((g.var(ddof=0) / g.size()).sum()) / g.ngroups
    assert paired.se == pytest.approx(se, rel=1e-6)


def test_bounds_do_not_move_with_the_bootstrap_seed(monkeypatch):
    # a 2.08-point grid (2 tasks x 24 pairs), where 2,000 draws moved a bound by a grid step
    a = _episodes([0.4, 0.6], 24, seed=7)
    b = _episodes([0.5, 0.6], 24, seed=8)
    exact = {(r.low, r.high) for r in (stats.paired_bootstrap(a, b, seed=s) for s in range(10))}
    assert len(exact) == 1
    (lo, hi), = exact
    step = 100 / 48
    assert abs(lo / step - round(lo / step)) < 1e-9 and abs(hi / step - round(hi / step)) < 1e-9  # on the grid
    # too fine a lattice for the exact distribution: drawn, and still stable to 0.1 point
    a = _episodes([0.4, 0.5, 0.6], 400, seed=1).iloc[:-2]
    b = _episodes([0.45, 0.5, 0.65], 400, seed=2).iloc[:-2]
    from analysis import bootstrap

    monkeypatch.setattr(bootstrap, "MAX_LATTICE", 1000)
    drawn = [stats.paired_bootstrap(a, b, seed=s) for s in range(6)]
    monkeypatch.undo()
    ref = stats.paired_bootstrap(a, b)
    assert ref.exact and not any(r.exact for r in drawn)
    lows, highs = [r.low for r in drawn], [r.high for r in drawn]
    print(f"drawn bounds over seeds: low {min(lows):.3f}..{max(lows):.3f}, high {min(highs):.3f}..{max(highs):.3f};"
          f" exact [{ref.low:.3f}, {ref.high:.3f}]")
    assert max(lows) - min(lows) <= 0.1 and max(highs) - min(highs) <= 0.1
    assert abs(np.mean(lows) - ref.low) <= 0.1 and abs(np.mean(highs) - ref.high) <= 0.1


def test_exact_distribution_equals_many_draws():
    from analysis import bootstrap

    rng = np.random.default_rng(0)
    seeds = [[bootstrap.strata(rng.choice([-1, 0, 1], size=n, p=[0.2, 0.5, 0.3])) for n in (10, 15)]
             for _ in range(3)]
    exact = bootstrap.distribution(seeds)
    drawn = bootstrap._drawn(seeds, 200_000, seed=1)
    assert exact.exact and exact.probs.sum() == pytest.approx(1.0)
    assert exact.se == pytest.approx(drawn.se, rel=0.01)
    mean = lambda d: float((d.values * d.probs).sum())  # noqa: E731
    assert mean(exact) == pytest.approx(mean(drawn), abs=0.05)
    assert exact.quantiles(0.95) == pytest.approx(drawn.quantiles(0.95), abs=0.35)


def test_t_quantiles_known_values():
    from analysis.bootstrap import t_quantile

    for df, want in ((1, 12.7062), (2, 4.3027), (3, 3.1824), (4, 2.7764), (9, 2.2622), (30, 2.0423)):
        assert t_quantile(0.975, df) == pytest.approx(want, abs=1e-4)


def test_one_training_seed_is_the_checkpoint_interval():
    a, b = _correlated(seed=2)
    one = stats.method_bootstrap(a.assign(train_seed=0), b.assign(train_seed=0))
    ck = stats.paired_bootstrap(a, b)
    assert (one.low, one.high, one.seeds, one.level) == (ck.low, ck.high, 1, "these checkpoints")
    assert ck.scenes == 180 and ck.episodes == 180  # 3 tasks x 60 episodes, one eval seed each


def _simulated_study(rng, seeds, tasks, n, tau, delta):
    """Per training seed a per-task rate for each arm (the method's true difference `delta` plus
    seed noise tau), episodes on shared scenes; -> the two arms' episode frames."""
    base = rng.uniform(0.35, 0.65, tasks)
    rows_a, rows_b = [], []
    for s in range(seeds):
        pa = base + rng.normal(0, tau, tasks)
        pb = base + delta + rng.normal(0, tau, tasks)
        u = rng.random((tasks, n))
        for t in range(tasks):
            for e in range(n):
                key = {"train_seed": s, "eval_seed": 0, "device_slot": "a", "task": f"t{t}", "episode": e}
                rows_a.append({**key, "success": bool(u[t, e] < pa[t])})
                rows_b.append({**key, "success": bool(u[t, e] < pb[t])})
    return pd.DataFrame(rows_a), pd.DataFrame(rows_b)


def test_method_interval_covers_the_true_difference():
    """1,000 simulated studies (4 training seeds per arm, 4 tasks, 25 episodes): the method
    interval covers the true 10-point difference at close to its 95%; the episode-only interval,
    which treats the training seeds' draws as fixed, covers it far less often."""
    from analysis import bootstrap

    rng = np.random.default_rng(1)
    seeds, tasks, n, tau, delta = 4, 4, 25, 0.2, 0.1
    hit_method = hit_episode = 0
    studies = 1000
    for _ in range(studies):
        # the strata directly (the frames' path is tested above; this keeps 1,000 studies fast)
        base = rng.uniform(0.35, 0.65, tasks)
        per_seed = []
        for _s in range(seeds):
            pa = base + rng.normal(0, tau, tasks)
            pb = base + delta + rng.normal(0, tau, tasks)
            u = rng.random((tasks, n))
            per_seed.append((u < pb[:, None]).astype(int) - (u < pa[:, None]).astype(int))
        st = [[bootstrap.strata(d[t]) for t in range(tasks)] for d in per_seed]
        lo, hi = bootstrap.distribution(st).quantiles(0.95, expand=seeds)
        hit_method += lo <= 100 * delta <= hi
        pooled = [bootstrap.strata(np.concatenate([d[t] for d in per_seed])) for t in range(tasks)]
        lo, hi = bootstrap.distribution([pooled]).quantiles(0.95)
        hit_episode += lo <= 100 * delta <= hi
    print(f"coverage at 95% over {studies} studies: method interval {hit_method / studies:.3f}, "
          f"episode-only interval {hit_episode / studies:.3f}")
    assert 0.93 <= hit_method / studies <= 0.97
    assert hit_episode / studies < 0.8
    # and the frame path gives the same interval as the strata path on one such study
    a, b = _simulated_study(np.random.default_rng(3), seeds, tasks, n, tau, delta)
    m = stats.method_bootstrap(a, b)
    st = [[bootstrap.strata(g_b["success"].astype(int).to_numpy() - g_a["success"].astype(int).to_numpy())
           for (_, g_a), (_, g_b) in zip(sa.groupby("task"), sb.groupby("task"), strict=True)]
          for (_, sa), (_, sb) in zip(a.groupby("train_seed"), b.groupby("train_seed"), strict=True)]
    assert (m.low, m.high) == bootstrap.distribution(st).quantiles(0.95, expand=seeds)


def test_seed_differences_and_the_seeds_a_width_takes():
    """Each seed's paired difference is the mean over tasks of its per-task difference; the seeds a
    half-width takes follow t(S-1) s / sqrt(S), and at a study's own seed count that projection is
    about the width its method interval has."""
    a, b = _simulated_study(np.random.default_rng(5), 4, 3, 40, 0.15, 0.1)
    by_hand = [100 * float(np.mean([gb["success"].mean() - ga["success"].mean()
                                    for (_, ga), (_, gb) in zip(sa.groupby("task"), sb.groupby("task"), strict=True)]))
               for (_, sa), (_, sb) in zip(a.groupby("train_seed"), b.groupby("train_seed"), strict=True)]
    assert stats.seed_differences(a, b) == pytest.approx(by_hand)
    # seeds kept as text (the report's frames) are still listed in numeric order: "2" before "10"
    a12, b12 = _simulated_study(np.random.default_rng(6), 12, 2, 10, 0.15, 0.1)
    as_text = stats.seed_differences(a12.assign(train_seed=a12["train_seed"].astype(str)),
                                     b12.assign(train_seed=b12["train_seed"].astype(str)))
    assert as_text == pytest.approx(stats.seed_differences(a12, b12))
    # the 3-seed reproduction's differences (+9.4, +26.0, +15.6; sd 8.4) take 7 seeds for 8 points
    diffs = [9.4, 26.0, 15.6]
    assert stats.seeds_for_half_width(diffs, 8.0) == 7
    sd = float(np.std(diffs, ddof=1))
    from analysis.bootstrap import t_quantile

    assert t_quantile(0.975, 6) * sd / math.sqrt(7) <= 8.0 < t_quantile(0.975, 5) * sd / math.sqrt(6)
    assert stats.seeds_for_half_width([5.0], 8.0) is None and stats.seeds_for_half_width([1.0, 1.0], 8.0) == 2
    widths = []
    for seed in range(20):
        a, b = _simulated_study(np.random.default_rng(100 + seed), 4, 3, 40, 0.15, 0.1)
        m = stats.method_bootstrap(a, b)
        d = stats.seed_differences(a, b)
        widths.append((m.high - m.low) / 2 / (t_quantile(0.975, 3) * float(np.std(d, ddof=1)) / 2))
    assert 0.7 <= float(np.median(widths)) <= 1.4, widths


def test_the_projected_half_width_is_the_method_interval_s_at_a_sizing_s_seed_count():
    """At 8 and 12 seeds (3 tasks, 32 episodes, seed noise comparable to the episodes', as in the
    miniature) the projection with each seed's episode resampling is the interval's half-width within
    5%; without that term it falls short, as t(S-1) s / sqrt(S) did for the 8-seed reproduction."""
    for seeds in (8, 12):
        with_w, without = [], []
        for k in range(6):
            a, b = _simulated_study(np.random.default_rng(200 + k), seeds, 3, 32, 0.1, 0.1)
            m = stats.method_bootstrap(a, b)
            sd = float(np.std(stats.seed_differences(a, b), ddof=1))
            w = stats.episode_variance(a, b)
            half = (m.high - m.low) / 2
            with_w.append(half / stats.method_half_width(sd, seeds, w))
            without.append(half / stats.method_half_width(sd, seeds))
        print(f"{seeds} seeds: interval / projection {np.round(with_w, 3)}, without episodes {np.round(without, 3)}")
        assert all(0.95 <= r <= 1.05 for r in with_w), with_w
        assert float(np.median(without)) > 1.03
    # the episode term by hand: one seed, two tasks of 4 pairs, d = (+1, 0, 0, -1) and (+1, +1, 0, 0)
    a = pd.DataFrame([{"train_seed": 0, "eval_seed": 0, "device_slot": "a", "task": t, "episode": e, "success": False}
                      for t in ("x", "y") for e in range(4)])
    b = a.assign(success=[True, False, False, False, True, True, False, False])
    a.loc[3, "success"] = True
    var = (0.5 / 4 + (0.5 - 0.25) / 4) / 4  # var(d) / n per task, over T^2
    assert stats.episode_variance(a, b) == pytest.approx(1e4 * var)
    # the 8-seed reproduction: its seeds' differences (sd 10.8) and its episode term (27.9 points^2) project
    # 10.2 points at 8 seeds (its interval: 10.0), 12 seeds at that spread, and 13 for an 80% chance that
    # the added seeds keep the width under 8 (the preset's count)
    eight = [9.4, 26.0, 15.6, -1.0, 15.6, 30.2, 26.0, 7.3]
    assert stats.method_half_width(float(np.std(eight, ddof=1)), 8, 27.9) == pytest.approx(10.2, abs=0.05)
    assert stats.seeds_for_half_width(eight, 8.0, within=27.9) == 12
    assert stats.assured_seeds(eight, 8.0, within=27.9) == 13
    assert stats.assured_seeds(eight, 8.0, within=27.9, chance=0.5) == 11
    assert stats.assured_seeds([5.0], 8.0) is None


def test_variance_components_unbalanced_counts_by_hand():
    # 3 seeds x 2 devices [[50, 54], [52, 57], [47, 53]]: MS_seed 61/6, MS_dev 37.5, MS_res 1/2
    runs = pd.DataFrame({"eval_seed": [0, 0, 1, 1, 2, 2], "device_slot": ["a", "b"] * 3,
                         "avg": [50.0, 54.0, 52.0, 57.0, 47.0, 53.0]})
    c = stats.variance_components(runs)
    assert c.seed == pytest.approx((61 / 6 - 0.5) / 2) and c.device == pytest.approx(37.0 / 3)
    assert c.residual == pytest.approx(0.5) and (c.n_seeds, c.n_devices) == (3, 2)


def _outcomes(seed_sd, scene_sd, seeds=6, scenes=60, reps=4, seed=0):
    """Episodes from a known model: logit = scene effect + training-seed effect, each replay
    (eval seed) an independent draw."""
    rng = np.random.default_rng(seed)
    scene = rng.normal(0, scene_sd, scenes)
    rows = []
    for s in range(seeds):
        eff = rng.normal(0, seed_sd)
        p = 1 / (1 + np.exp(-(scene + eff)))
        for r in range(reps):
            ok = rng.random(scenes) < p
            rows += [{"train_seed": s, "eval_seed": r, "device_slot": "a", "task": f"t{c % 3}", "episode": c,
                      "success": bool(ok[c])} for c in range(scenes)]
    return pd.DataFrame(rows)


def test_outcome_variance_split_finds_the_source():
    only_scenes = stats.outcome_components(_outcomes(seed_sd=0.0, scene_sd=3.0))
    only_seeds = stats.outcome_components(_outcomes(seed_sd=2.0, scene_sd=0.0))
    only_noise = stats.outcome_components(_outcomes(seed_sd=0.0, scene_sd=0.0))
    assert only_scenes.scene > 20 * only_scenes.seed and only_scenes.scene > 0.4 * only_scenes.total
    assert only_seeds.seed > 20 * only_seeds.scene and only_seeds.seed > 0.2 * only_seeds.total
    assert only_noise.noise > 0.9 * only_noise.total  # a 0/1 outcome at p = 0.5: 2,500 points^2
    for c in (only_scenes, only_seeds, only_noise):  # the parts add up to about the whole
        assert c.scene + c.seed + c.seed_scene + c.noise == pytest.approx(c.total, rel=0.15)
    one = stats.outcome_components(_outcomes(0.0, 3.0, seeds=1))
    assert one.seed is None and one.scene > 0.4 * one.total and (one.scenes, one.replicates) == (60, 4)
    with pytest.raises(ThawError, match="every scene replayed by every eval run"):
        stats.outcome_components(_outcomes(0.0, 3.0).iloc[:-1])
