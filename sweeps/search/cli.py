"""`thaw search SPEC` and `thaw search report SPEC` (registered through thaw.commands)."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli.args import positive_float
from harness.errors import ThawError


def _root(args, spec_name: str) -> Path:
    return Path(args.root) if args.root else Path("searches") / spec_name


def cmd_search(args: argparse.Namespace) -> int:
    words = list(args.words)
    if words[0] == "report":
        if len(words) != 2:
            raise ThawError("usage: thaw search report SPEC [--root DIR]")
        from sweeps.search.report import report
        from sweeps.search.spec import load_search_spec

        name = words[1] if args.root else load_search_spec(words[1]).name
        print(report(_root(args, name)), end="")
        return 0
    if len(words) != 1:
        raise ThawError("usage: thaw search SPEC [--root DIR] [--profile local|slurm|FILE]")
    from sweeps.profiles import load_profile
    from sweeps.search.driver import run_search
    from sweeps.search.report import report
    from sweeps.search.spec import load_search_spec

    spec = load_search_spec(words[0])
    profile = load_profile(args.profile)
    root = _root(args, spec.name)
    run_search(spec, root, profile, timeout_s=args.timeout)
    print(report(root), end="")
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("search", help="Optuna hyperparameter search: `thaw search SPEC`, `thaw search report SPEC`")
    p.add_argument("words", nargs="+", metavar="[report] SPEC", help="a search spec (name or YAML path)")
    p.add_argument("--root", help="search folder (default: searches/<spec name>)")
    p.add_argument("--profile", default="local", help="cluster profile: local (default), slurm, or a YAML path")
    p.add_argument("--timeout", type=positive_float, default=None, help="give up after this many seconds")
    p.set_defaults(func=cmd_search)
