"""`thaw variance`, `thaw trials` and `thaw curves` (registered through the thaw.commands entry-point group)."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli.args import open_unit, positive_float
from harness.errors import ThawError


def _results(path: str, errors_as_failures: bool = False):
    from analysis.load import load_results

    if not Path(path).exists():
        raise ThawError(f"results folder '{path}' does not exist (pass --results DIR)")
    return load_results(path, errors_as_failures=errors_as_failures)


def cmd_variance(args: argparse.Namespace) -> int:
    from analysis.variance_report import compare_report, variance_report

    if args.compare:
        print(compare_report(_results(args.results, args.errors_as_failures), *args.compare), end="")
        return 0
    print(variance_report(_results(args.results, args.errors_as_failures), checkpoint=args.checkpoint, gain=args.gain,
                          power=args.power, alpha=args.alpha, where=tuple(args.where)), end="")
    return 0


def cmd_bench_sequential(args: argparse.Namespace) -> int:
    from analysis.sequential import benchmark

    print(f"sequential comparison (rounds of {args.round} matched pairs, cap {args.cap}) vs a fixed-size design, "
          f"{args.sims} simulated comparisons per row (counts, not timings)")
    print("| true difference | sequential: mean pairs used | resolved by the cap | fixed design of that power |")
    print("|---|---|---|---|")
    sized = None
    for delta in args.delta:
        row = benchmark(delta=delta / 100, round_pairs=args.round, cap=args.cap, sims=args.sims, seed=args.seed)
        sized = sized or row["fixed_pairs"]  # the fixed design is sized for the first (smallest) difference
        fixed = (f"{row['fixed_pairs']} pairs" if sized == row["fixed_pairs"] else
                 f"{sized} pairs (sized for {args.delta[0]:g} points)")
        print(f"| {100 * row['delta']:.0f} points | {row['mean_pairs']:.0f} | {100 * row['power']:.0f}% | {fixed} |")
    return 0


def cmd_trials_add(args: argparse.Namespace) -> int:
    from analysis.trials import add_trials

    outcomes = [o for chunk in args.outcomes for o in chunk.replace(",", " ").split()]
    if not outcomes:
        raise ThawError("give at least one outcome, e.g. `thaw trials add ... 1 1 0 1`")
    rows = add_trials(args.results, args.policy, args.task, args.platform, outcomes, note=args.note)
    k = sum(r["success"] for r in rows)
    print(f"recorded {len(rows)} trials ({k} successes) for {args.policy} / {args.task} / {args.platform}")
    return 0


def cmd_trials_import(args: argparse.Namespace) -> int:
    from analysis.trials import import_csv

    n = import_csv(args.results, args.csv)
    print(f"imported {n} trials from {args.csv} into {args.results}")
    return 0


def cmd_trials_show(args: argparse.Namespace) -> int:
    from analysis.trials import summarize_trials

    summary = summarize_trials(_results(args.results).trials)
    if summary.empty:
        print("no trials recorded")
        return 0
    for r in summary.itertuples():
        print(f"{r.policy:<20} {r.task:<10} {r.platform:<14} {r.rate:5.1f}%  {r.k}/{r.n}  "
              f"95% Wilson CI [{r.ci_low:.1f}, {r.ci_high:.1f}]")
    return 0


def cmd_curves(args: argparse.Namespace) -> int:
    from analysis.curves import plot_curves

    for path in plot_curves(args.runs, args.out):
        print(f"wrote {path}")
    return 0


def _group(text: str):
    from analysis.report import Group

    label, sep, filters = text.partition(":")
    if not sep or not label.strip():
        raise ThawError(f"--group '{text}' must look like LABEL:FILTER[,FILTER...], e.g. baseline:align.weight=0")
    return Group(label.strip(), tuple(f.strip() for f in filters.split(",") if f.strip()))


def cmd_report(args: argparse.Namespace) -> int:
    from analysis.report import recipe_report

    groups = [_group(g) for g in args.group]
    if not groups:
        raise ThawError("give at least one --group LABEL:FILTER (the first is the reference)")
    from harness.io import read_json_file

    times = read_json_file(args.stage_times, "--stage-times file") if args.stage_times else []
    if not isinstance(times, list) or not all(
            isinstance(t, list) and len(t) == 2 and isinstance(t[0], str) and isinstance(t[1], int | float)
            and not isinstance(t[1], bool) for t in times):
        raise ThawError(f"--stage-times file '{args.stage_times}' must hold a JSON list of [stage, seconds] pairs")
    figures = []
    for f in args.figure:
        path, _, caption = f.partition(":")
        if not Path(path).is_file():
            raise ThawError(f"--figure '{path}' does not exist; give the path of an image file")
        figures.append((Path(path), caption or Path(path).stem.replace("_", " ")))
    compare = []
    for c in args.compare:
        other, sep, ref = c.partition(":")
        if not sep:
            raise ThawError(f"--compare '{c}' must look like GROUP:REFERENCE (two group labels)")
        compare.append((other, ref))
    rep = recipe_report(_results(args.results, args.errors_as_failures), groups, args.title, stage_times=[tuple(t) for t in times],
                        figures=figures, notes=args.note, compare=compare)
    for path in rep.write(args.out):
        print(f"wrote {path}")
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("report", help="one-page report (Markdown + standalone HTML): success per group, CIs, verdict")
    p.add_argument("--results", default="results", help="results store folder")
    p.add_argument("--out", default="report", help="folder for report.md and report.html")
    p.add_argument("--group", action="append", default=[], metavar="LABEL:FILTERS",
                   help="a policy group, e.g. 'baseline:align.weight=0' (repeatable; the first is the reference)")
    p.add_argument("--title", default="THAW recipe report")
    p.add_argument("--stage-times", help="JSON list of [stage, seconds]")
    p.add_argument("--figure", action="append", default=[], metavar="PATH[:CAPTION]")
    p.add_argument("--note", action="append", default=[], help="a paragraph placed first (repeatable)")
    p.add_argument("--compare", action="append", default=[], metavar="GROUP:REFERENCE",
                   help="paired comparison of two groups (repeatable; default: each group vs the first)")
    p.add_argument("--errors-as-failures", action="store_true",
                   help="count episodes that ended in an error (simulator, policy, server) as failures "
                        "instead of leaving them out of success rates")
    p.set_defaults(func=cmd_report)

    p = verbs.add_parser("curves", help="plot training losses of run folders (PNG + PDF)")
    p.add_argument("runs", nargs="+", help="training run folders (with metrics.jsonl)")
    p.add_argument("--out", default="figures/training_curves", help="output path stem")
    p.set_defaults(func=cmd_curves)

    p = verbs.add_parser("variance", help="seed/device variance of each checkpoint's runs and the power to detect a gain")
    p.add_argument("--results", default="results", help="results store folder")
    p.add_argument("--checkpoint", help="only this checkpoint id")
    p.add_argument("--gain", type=positive_float, default=3.0, help="gain to detect, in success-rate points (default 3)")
    p.add_argument("--power", type=open_unit, default=0.8)
    p.add_argument("--alpha", type=open_unit, default=0.05, help="two-sided significance level")
    p.add_argument("--where", action="append", default=[], metavar="FILTER", help="run filter, e.g. benchmark=libero")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"),
                   help="instead: paired CIs of B minus A on the episodes both saw; A and B are checkpoint ids, or "
                        "run filters (align.weight=0,tag.study=main) selecting one checkpoint per training seed, "
                        "which adds the method interval over training seeds")
    p.add_argument("--errors-as-failures", action="store_true",
                   help="count episodes that ended in an error (simulator, policy, server) as failures "
                        "instead of leaving them out of success rates")
    p.set_defaults(func=cmd_variance)

    from harness.cli.args import bench_verbs, positive_int

    p = bench_verbs(verbs).add_parser("sequential", help="matched pairs a sequential comparison uses at a true "
                                                         "difference, against the fixed-size design of equal power")
    p.add_argument("--delta", type=positive_float, nargs="+", default=[10.0, 20.0],
                   help="true differences in points; the fixed design is sized for the first (default 10 20)")
    p.add_argument("--sims", type=positive_int, default=300, help="simulated comparisons per difference (default 300)")
    p.add_argument("--round", type=positive_int, default=20, help="matched pairs per round (default 20)")
    p.add_argument("--cap", type=positive_int, default=900, help="matched pairs at most (default 900)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_bench_sequential)

    trials = verbs.add_parser("trials", help="record and summarize real-robot trials (Table III)")
    tv = trials.add_subparsers(dest="trials_verb", required=True, metavar="ACTION")
    p = tv.add_parser("add", help="append trial outcomes for one (policy, task, platform)")
    p.add_argument("--results", default="results")
    p.add_argument("--policy", required=True)
    p.add_argument("--task", required=True)
    p.add_argument("--platform", required=True)
    p.add_argument("--note", default="")
    p.add_argument("outcomes", nargs="+", help="1/0, yes/no or true/false per trial")
    p.set_defaults(func=cmd_trials_add)
    p = tv.add_parser("import", help="import a CSV with columns policy, task, platform, success[, trial, note]")
    p.add_argument("--results", default="results")
    p.add_argument("csv")
    p.set_defaults(func=cmd_trials_import)
    p = tv.add_parser("show", help="success %%, k/n and Wilson 95%% CI per cell")
    p.add_argument("--results", default="results")
    p.set_defaults(func=cmd_trials_show)
