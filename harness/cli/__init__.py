"""The `thaw` command: one verb per action.

Every verb comes from the package that owns it, through the `thaw.commands` entry-point group
(pyproject.toml): each entry is a `register(verbs)` function taking the argparse sub-parsers
object. This module only assembles them, so it imports no package above it and no verb module.
Errors a user can cause (bad config, missing folders) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points

from harness.errors import ThawError

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # weights come from local folders only


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="thaw", description="THAW harness: world-model alignment for VLA students")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for entry in sorted(entry_points(group="thaw.commands"), key=lambda e: e.name):
        try:
            register = entry.load()
        except ImportError as exc:  # one broken or missing package must not take every verb down
            print(f"thaw: warning: verbs of '{entry.name}' unavailable ({exc})", file=sys.stderr)
            continue
        register(verbs)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ThawError as exc:
        print(f"thaw: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("thaw: interrupted", file=sys.stderr)
        return 130
