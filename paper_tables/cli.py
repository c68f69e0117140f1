"""`thaw tables`, `thaw figures` and `thaw bench-tables` (registered through thaw.commands)."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.errors import ThawError
from harness.io import atomic_write_text

FORMATS = {"latex": "tex", "md": "md", "csv": "csv"}


def _load(path: str, errors_as_failures: bool = False):
    from analysis.load import load_results

    root = Path(path)
    if not root.exists():
        raise ThawError(f"results folder '{root}' does not exist (pass --results DIR)")
    return load_results(root, errors_as_failures=errors_as_failures)


def _selected(names: list[str] | None):
    from paper_tables.specs import TABLES

    names = names or list(TABLES)
    unknown = [n for n in names if n not in TABLES]
    if unknown:
        raise ThawError(f"unknown table '{unknown[0]}'; tables: {', '.join(TABLES)}")
    return [TABLES[n] for n in names]


def write_tables(res, out: Path, tables, formats, where=(), dry_runs: bool = False) -> list[Path]:
    from paper_tables import render
    from paper_tables.fill import fill, scores_for

    scores = scores_for(res)  # once for every table
    written = []
    for spec in tables:
        ft = fill(spec, res, scores, tuple(where), dry_runs=dry_runs)
        for fmt in formats:
            main = {"latex": render.latex, "md": render.markdown,
                    "csv": lambda f: render.to_csv(render.csv_rows(f))}[fmt](ft)
            repro = {"latex": render.reproduced_latex, "md": render.reproduced_markdown,
                     "csv": render.reproduced_csv}[fmt](ft)
            written.append(atomic_write_text(out / f"table_{spec.id}.{FORMATS[fmt]}", main))
            written.append(atomic_write_text(out / f"table_{spec.id}_reproduced.{FORMATS[fmt]}", repro))
    return written


def cmd_tables(args: argparse.Namespace) -> int:
    from paper_tables import render
    from paper_tables.fill import fill, scores_for

    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ThawError(f"unknown format '{bad[0]}'; formats: {', '.join(FORMATS)}")
    res = _load(args.results, args.errors_as_failures)
    tables = _selected(args.table)
    written = write_tables(res, Path(args.out), tables, formats, args.where, args.dry_runs)
    if args.show:
        scores = scores_for(res)
        for spec in tables:
            print(render.markdown(fill(spec, res, scores, tuple(args.where), dry_runs=args.dry_runs)))
    for note in res.notes:
        print(f"note: {note}")
    print(f"wrote {len(written)} files for tables {', '.join(t.id for t in tables)} to {args.out} "
          f"({len(res.evals)} eval runs, {len(res.episodes)} episodes, {len(res.errors)} errors, "
          f"{len(res.trials)} trials)")
    return 0


def cmd_figures(args: argparse.Namespace) -> int:
    from paper_tables.figures import write_figures

    res = _load(args.results)
    paths = write_figures(res, Path(args.out))
    print(f"wrote {len(paths)} figures to {args.out}: " + ", ".join(sorted({p.stem for p in paths})))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from paper_tables.timing import run_bench

    print(run_bench(args.rows, seed=args.seed))
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("tables", help="write every paper table (LaTeX, Markdown, CSV, and paper-vs-ours) from results")
    p.add_argument("--results", default="results", help="results store folder (default: results)")
    p.add_argument("--out", default="tables", help="folder to write (default: tables)")
    p.add_argument("--table", action="append", help="only this table (I..VI); repeatable")
    p.add_argument("--format", default="latex,md,csv", help="comma list of latex, md, csv")
    p.add_argument("--where", action="append", default=[], metavar="FILTER",
                   help="extra run filter for our rows, e.g. tag.sweep=paper-main; repeatable")
    p.add_argument("--show", action="store_true", help="also print the Markdown tables")
    p.add_argument("--errors-as-failures", action="store_true",
                   help="count episodes that ended in an error as failures instead of leaving them out")
    p.add_argument("--dry-runs", action="store_true",
                   help="fill our rows from dry runs (`thaw sweep launch --dry-scale`) only; every table says so "
                        "(without it, dry runs are never read)")
    p.set_defaults(func=cmd_tables)

    p = verbs.add_parser("figures", help="write the paper's figures (PNG and PDF) from results")
    p.add_argument("--results", default="results", help="results store folder")
    p.add_argument("--out", default="figures", help="folder to write")
    p.set_defaults(func=cmd_figures)

    p = verbs.add_parser("bench-tables", help="benchmark: time to aggregate N episode rows into all tables")
    p.add_argument("--rows", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_bench)
