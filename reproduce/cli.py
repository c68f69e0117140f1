"""`thaw reproduce` (registered through the thaw.commands entry-point group)."""

from __future__ import annotations

import argparse


def cmd_reproduce(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from harness.errors import ThawError
    from reproduce import compare
    from reproduce.app import Reproduction

    preset = "quick" if args.quick else args.preset
    out = args.out or f"runs/reproduce-{preset}"
    rep = Reproduction(preset, out, tuple(args.train_seeds) if args.train_seeds is not None else None,
                       native_kernels=args.native_kernels)
    rep.limit_kernels()  # before anything here imports torch, whose kernels are chosen once
    if args.compare_to:  # refused before hours of work, not after
        if args.publish and Path(args.publish).resolve() == Path(args.compare_to).resolve():
            raise ThawError(f"--publish and --compare-to name one folder ('{args.compare_to}'): the report would be "
                            "compared with itself; publish elsewhere, or compare first and publish after")
        compare.check_comparable(preset, Path(args.compare_to))
        advice = compare.kernel_advice(compare.report_kernels(Path(args.compare_to)), compare.kernels_here(),
                                       dict(os.environ))
        if advice:
            print(advice, flush=True)
    rep.run(fresh=args.fresh, progress=not args.no_progress, publish=args.publish)
    if not args.compare_to:
        return 0
    differences, runs = compare.compare_reports(rep.out / "report", Path(args.compare_to))
    print("\n".join(compare.describe(differences, runs, Path(args.compare_to))))
    return 1 if differences else 0


def register(verbs) -> None:
    from reproduce.app import PRESETS

    p = verbs.add_parser("reproduce", help="the whole recipe end to end on this machine (resumable)")
    p.add_argument("--preset", default="tiny", choices=list(PRESETS),
                   help="; ".join(f"{k}: {v.description}" for k, v in PRESETS.items()))
    p.add_argument("--quick", action="store_true", help="same as --preset quick")
    p.add_argument("--out", help="output folder (default runs/reproduce-PRESET)")
    p.add_argument("--fresh", action="store_true", help="delete the output folder and start over")
    p.add_argument("--publish", metavar="DIR", help="also copy the finished report (md, html, figures) to DIR")
    p.add_argument("--compare-to", metavar="DIR",
                   help="then compare the report with a published one (e.g. docs/reproduce-tiny): every run's episode "
                        "outcomes and the teachers' figures; exit 1 if they differ")
    p.add_argument("--train-seeds", type=int, nargs="+", metavar="SEED",
                   help="train and evaluate only these training seeds' students (default: the preset's "
                        "reproduce.train_seeds); with --compare-to, their runs are checked against the published ones")
    p.add_argument("--native-kernels", action="store_true",
                   help="run this CPU's own floating-point kernels, not the preset's (tiny: AVX2, its published "
                        "report's): faster or slower by CPU, and its figures then need not be the published ones")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (one line per stage still)")
    p.set_defaults(func=cmd_reproduce)
