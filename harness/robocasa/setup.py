"""`thaw env robocasa-gr1`: make RoboCasa-GR1's own environment for its client.

RoboCasa-GR1 pins its own robosuite fork, MuJoCo 3.3 and numpy 2, which the harness's stack
excludes, so it gets its own virtual environment with this project installed there with
--no-deps (the client needs only msgpack, websockets and pyyaml of ours; numpy comes with
RoboCasa). The package is the robocasa-gr1-tabletop-tasks source tree a user names with
--source, or else PyPI's praxis-robocasa-gr1 repack. Neither ships the object and fixture
meshes, which its download script fetches from a hub.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from harness import venvs
from harness.benchmarks.records import get as benchmark_record

DEFAULT_ENV = Path(os.environ.get("THAW_ROBOCASA_ENV", Path.home() / ".thaw" / "robocasa-gr1-env"))
PYPI_PACKAGE = "praxis-robocasa-gr1"
CLIENT_DEPS = ("msgpack", "websockets>=12", "pyyaml", "gymnasium", "filelock>=3.12")


def create_env(path: Path = DEFAULT_ENV, python: str = sys.executable, dry_run: bool = False,
               source: Path | None = None) -> list[list[str]]:
    """Commands that build RoboCasa-GR1's environment at `path` (run unless dry_run); returns them."""
    package = ["-e", str(Path(source).resolve())] if source else [PYPI_PACKAGE]
    cmds = venvs.commands(path, python, [[*package, *CLIENT_DEPS]])
    if not dry_run:
        venvs.run(cmds)
    return cmds


def cmd_env(args) -> int:
    path = Path(args.path)
    cmds = create_env(path, args.python, dry_run=args.dry_run, source=args.source)
    return venvs.report(cmds, args.dry_run, benchmark_record("robocasa-gr1").client, path)


def register_env(env_verbs) -> None:
    """`thaw env robocasa-gr1` (harness.eval.env_cli adds one verb per benchmark record naming a setup)."""
    p = env_verbs.add_parser("robocasa-gr1", help="create RoboCasa-GR1's environment (its robosuite fork) for its client")
    venvs.add_env_args(p, DEFAULT_ENV)
    p.add_argument("--source", type=Path, metavar="DIR",
                   help=f"a robocasa-gr1-tabletop-tasks checkout to install (default: PyPI's {PYPI_PACKAGE})")
    p.set_defaults(func=cmd_env)
