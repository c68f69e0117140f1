"""The text `thaw variance` prints: per checkpoint, where its run-to-run spread comes from, and
what that spread lets a comparison claim (episodes and protocol runs needed, smallest gain)."""

from __future__ import annotations

import math

import pandas as pd

from analysis import stats
from analysis.aggregate import run_scores, summarize
from analysis.filters import mask
from analysis.load import Results
from harness.errors import ThawError


def variance_report(res: Results, checkpoint: str | None = None, gain: float = 3.0, power: float = 0.8,
                    alpha: float = 0.05, where: tuple[str, ...] = ()) -> str:
    evals = res.evals
    if evals.empty:
        return "no evaluation runs in the results; nothing to analyse\n"
    evals = evals[mask(evals, list(where), what="--where")]
    if checkpoint is not None:
        if checkpoint not in set(evals["checkpoint_id"]):
            known = ", ".join(sorted(map(str, set(evals["checkpoint_id"]))))[:300]
            raise ThawError(f"no eval runs of checkpoint '{checkpoint}'; checkpoints: {known}")
        evals = evals[evals["checkpoint_id"] == checkpoint]
    scores = run_scores(res.episodes, evals).join(evals.set_index("run_id")[["checkpoint_id", "benchmark",
                                                                             "eval_seed", "device_slot"]])
    lines = [*(f"note: {n}" for n in res.notes),
             f"power settings: alpha={alpha} two-sided, power={power}, gain to detect {gain:+.1f} points", ""]
    for ckpt, runs in scores.groupby("checkpoint_id", sort=True):
        s = summarize(runs["avg"])
        eps = int(runs["episodes"].mean())
        lines.append(f"checkpoint {ckpt} ({runs['benchmark'].iloc[0]}): {s.n} runs, {eps} episodes per run")
        if s.mean is None:
            lines += ["  no complete runs (a suite is missing)", ""]
            continue
        std = "n/a (one run)" if s.std is None else f"{s.std:.2f}"
        lines.append(f"  success {s.mean:.1f}%, std {std} (ddof={s.ddof}, n={s.n})")
        eps_ck = res.episodes[res.episodes["run_id"].isin(runs.index)].merge(
            runs[["eval_seed", "device_slot"]], left_on="run_id", right_index=True)
        lines.append(f"  {stats.scenes(eps_ck):,} distinct scenes (initial states) behind {len(eps_ck):,} episodes "
                     f"in {s.n} runs")
        lines.append(_outcome_line(eps_ck))
        if res.errors is not None and res.errors["run_id"].isin(runs.index).any():
            err = res.errors[res.errors["run_id"].isin(runs.index)]
            kinds = ", ".join(f"{k} {n}" for k, n in err["end_reason"].value_counts().sort_index().items())
            lines.append(f"  errors: {len(err)} episodes ended in an error ({kinds}); not in the rates above")
        try:
            c = stats.variance_components(runs.reset_index(), "avg", episodes=eps)
            lines.append(f"  variance (points^2) from {c.n_seeds} seeds x {c.n_devices} device slots: "
                         f"seed {c.seed:.3f}, device {c.device:.3f}, residual {c.residual:.3f}; "
                         f"total {c.total:.3f}; episode sampling alone {c.binomial:.3f}")
        except ThawError as exc:
            if runs["device_slot"].nunique() == 1 and "+" in str(runs["device_slot"].iloc[0]):
                lines.append("  variance decomposition: the device component is not measured (every slot ran on "
                             "identical hardware); only seeds vary")
            else:
                lines.append(f"  variance decomposition skipped: {exc}")
        p = s.mean / 100
        if 0 < p < 1 and p + gain / 100 < 1:
            n_ep = stats.episodes_per_arm(p, p + gain / 100, alpha, power)
            lines.append(f"  to detect {gain:+.1f} points: {n_ep:,} episodes per arm (two-proportion test, "
                         f"episode noise only)")
        else:
            lines.append(f"  to detect {gain:+.1f} points: impossible from {s.mean:.1f}% (rate would leave 0-100%)")
        if s.std:
            lines.append(f"  to detect {gain:+.1f} points: {stats.runs_per_arm(s.std, gain, alpha, power)} protocol "
                         f"runs per arm (measured run std {s.std:.2f})")
            lines.append(f"  smallest gain the current {s.n} runs per arm resolve: "
                         f"{stats.smallest_gain_runs(s.std, s.n, alpha, power):.2f} points")
        if 0 < p < 1:
            g = stats.smallest_gain_episodes(p, eps * s.n, alpha, power)
            txt = "none below 100%" if math.isnan(g) else f"{g:.2f} points"
            lines.append(f"  smallest gain {eps * s.n:,} episodes per arm resolve (episode noise only): {txt}")
        lines.append("")
    return "\n".join(lines)


def _outcome_line(episodes: pd.DataFrame, indent: str = "  ") -> str:
    try:
        c = stats.outcome_components(episodes)
    except ThawError as exc:
        return f"{indent}outcome variance split skipped: {exc}"
    seed = "" if c.seed is None else f"training seed {c.seed:.0f}, seed x scene {c.seed_scene:.0f}, "
    return (f"{indent}one episode's outcome variance (points^2) from {c.seeds} training seed(s) x {c.scenes} scenes x "
            f"{c.replicates} runs: scene {c.scene:.0f}, {seed}policy noise {c.noise:.0f}; total {c.total:.0f}")


def _arm(res: Results, spec: str) -> pd.DataFrame:
    """The episodes of one arm: a checkpoint id, or run filters ("align.weight=0,tag.study=main")
    that may select one checkpoint per training seed (a method)."""
    evals = res.evals
    known = sorted(map(str, set(evals["checkpoint_id"])))
    if spec in known:
        chosen = evals[evals["checkpoint_id"] == spec]
    elif any(op in spec for op in ("=", "<", ">", " in ")):
        chosen = evals[mask(evals, [f.strip() for f in spec.split(",") if f.strip()], what="--compare")]
        if chosen.empty:
            raise ThawError(f"--compare '{spec}' selects no eval runs")
    else:
        raise ThawError(f"no eval runs of checkpoint '{spec}' (give a checkpoint id or run filters such as "
                        f"align.weight=0); checkpoints: {', '.join(known)[:300]}")
    cols = ["run_id", "checkpoint_id", "eval_seed", "device_slot"]
    seeds = chosen["train.seed"] if "train.seed" in chosen else pd.Series(0, index=chosen.index)
    runs = chosen[cols].assign(train_seed=seeds.astype(str))
    eps = res.episodes.drop(columns=[c for c in ("eval_seed", "device_slot") if c in res.episodes.columns])
    return eps.merge(runs, on="run_id")


def _checkpoint_frame(eps: pd.DataFrame) -> pd.DataFrame:
    # episode-only pairing across several training seeds: seed s of A meets seed s of B
    return eps.assign(eval_seed=eps["train_seed"] + "/" + eps["eval_seed"].astype(str))


def compare_report(res: Results, a: str, b: str, confidence: float = 0.95) -> str:
    """Paired CIs of B minus A over the episodes both saw (same seeds, devices, scenes).

    Each arm is a checkpoint or a method (run filters selecting one checkpoint per training
    seed). With two or more shared training seeds the method interval (training seeds, then
    matched episodes) comes first, and the episode-only interval is labelled as being about these
    checkpoints; with one seed only the latter exists, and the text says so."""
    ea, eb = _arm(res, a), _arm(res, b)
    pct = f"{100 * confidence:.0f}%"
    out = [f"note: {n}" for n in res.notes]
    shared = sorted(set(ea["train_seed"]) & set(eb["train_seed"]))
    for name, arm in ((a, ea), (b, eb)):
        if arm["train_seed"].nunique() >= 2:
            out.append(f"{name}:" + _outcome_line(arm, indent=" "))
    if len(shared) >= 2:
        m = stats.method_bootstrap(ea, eb, confidence=confidence)
        out.append(f"{b} - {a}: {m.diff:+.2f} points, {pct} method CI [{m.low:+.2f}, {m.high:+.2f}] (se {m.se:.2f}; "
                   f"hierarchical bootstrap: {m.seeds} training seeds, then matched episodes within task; "
                   f"{m.pairs} runs, {m.tasks} tasks, {m.episodes:,} matched episodes, {m.scenes:,} distinct scenes)")
    d = stats.paired_bootstrap(_checkpoint_frame(ea), _checkpoint_frame(eb), confidence=confidence)
    how = "exact bootstrap distribution" if d.exact else f"{stats.bootstrap.DRAWS:,} resamples"
    label = "these checkpoints" if len(shared) >= 2 else "these checkpoints only: one training seed, no method claim"
    out.append(f"{b} - {a}: {d.diff:+.2f} points, {pct} paired bootstrap CI [{d.low:+.2f}, {d.high:+.2f}] "
               f"({label}; se {d.se:.2f}; {d.pairs} seed x device pairs, {d.tasks} tasks, {d.episodes:,} matched "
               f"episodes, {d.scenes:,} distinct scenes, stratified by task, {how})")
    return "\n".join(out) + "\n"
