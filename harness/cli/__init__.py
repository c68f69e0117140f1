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

from harness.cli.extras import missing_extra
from harness.errors import ThawError

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # weights come from local folders only


class Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line, like every other error of the harness (the usage
    text is one `--help` away). Sub-parsers inherit the class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="thaw", description="THAW harness: world-model alignment for VLA students")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for entry in sorted(entry_points(group="thaw.commands"), key=lambda e: e.name):
        try:
            register = entry.load()
        except ImportError as exc:  # one broken or missing package must not take every verb down
            hint = missing_extra(exc) if isinstance(exc, ModuleNotFoundError) else None
            print(f"thaw: warning: verbs of '{entry.name}' unavailable ({hint or exc})", file=sys.stderr)
            continue
        register(verbs)
    return parser


def parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse `argv`; KEY=VALUE overrides may also follow options (`thaw eval CKPT --out X k=v`),
    which argparse alone leaves unrecognised once a verb's positionals are filled."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        if hasattr(args, "overrides") and all("=" in x and not x.startswith("-") for x in extra):
            args.overrides = [*(args.overrides or []), *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


# Errors the operating system raises about a path a person gave (a folder where a file goes, a
# file without write permission): one line naming the path. Others (FileNotFoundError among them)
# are bugs more often than not and keep their traceback.
PATH_ERRORS = (PermissionError, IsADirectoryError, NotADirectoryError, FileExistsError)


def disk_full_line(exc: OSError) -> str | None:
    """The one line for a full disk, a quota or a read-only filesystem (the machine's state, not a
    bug: what was finished before is kept, and a re-run resumes), or None for any other error."""
    from harness.io import DISK_ERRORS, disk_remedy

    if exc.errno not in DISK_ERRORS:
        return None
    where = f" writing '{exc.filename}'" if exc.filename else ""
    return f"{DISK_ERRORS[exc.errno]}{where}; {disk_remedy(exc.errno)}"


def main(argv: list[str] | None = None) -> int:
    args = parse(build_parser(), argv)
    try:
        code = args.func(args)
        sys.stdout.flush()  # inside the try: a closed pipe is reported here, not at interpreter exit
        return code
    except ThawError as exc:
        print(f"thaw: error: {exc}", file=sys.stderr)
        return 2
    except PATH_ERRORS as exc:
        if exc.filename is None:
            raise
        print(f"thaw: error: '{exc.filename}': {exc.strerror.lower()}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        # a bare install running a verb whose extra is absent: the install line, not a traceback
        line = missing_extra(exc, getattr(args, "verb", None))
        if line is None:
            raise
        print(f"thaw: error: {line}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `thaw ... | head` closed the pipe: stop writing, quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print("thaw: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # after BrokenPipeError, which is one
        line = disk_full_line(exc)
        if line is None:
            raise
        print(f"thaw: error: {line}", file=sys.stderr)
        return 2

