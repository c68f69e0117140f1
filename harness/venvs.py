"""Separate virtual environments for benchmarks whose pins conflict with the harness's own
(`thaw env libero`, `thaw env robocasa-gr1`): each gets its packages plus this project
installed with --no-deps, so its client can import harness code without the harness stack."""

from __future__ import annotations

import shlex
import subprocess
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]


def env_python(path: Path) -> Path:
    return Path(path) / "bin" / "python"


def exists(path: Path) -> bool:
    return env_python(path).exists()


def commands(path: Path, python: str, installs: list[list[str]], after: list[list[str]] = ()) -> list[list[str]]:
    """venv (when new) -> pip install each of `installs` -> this project --no-deps -> `after` commands.

    `installs` are pip arguments; `after` are whole commands run with the environment's python."""
    py = str(env_python(path))
    pip = [py, "-m", "pip", "install", "-q"]
    out = [] if exists(path) else [[python, "-m", "venv", str(path)]]
    out += [[*pip, *args] for args in installs]
    out.append([*pip, "--no-deps", "-e", str(PROJECT)])
    out += [[py, *args] for args in after]
    return out


def run(cmds: list[list[str]]) -> None:
    for cmd in cmds:
        subprocess.run(cmd, check=True)


def add_env_args(p, default: Path) -> None:
    """The arguments every `thaw env BENCHMARK` verb takes."""
    p.add_argument("--path", default=str(default), help=f"virtual environment folder (default {default})")
    p.add_argument("--python", default="python3", help="interpreter that creates it (Python 3.10/3.11)")
    p.add_argument("--dry-run", action="store_true", help="print the commands only")


def report(cmds: list[list[str]], dry_run: bool, client: str, path: Path) -> int:
    """What `thaw env BENCHMARK` did (or would do), and the command line of the benchmark's client."""
    for cmd in cmds:
        print(("would run: " if dry_run else "ran: ") + shlex.join(cmd))
    print(f"client: {path}/bin/python -m {client} --url ws://127.0.0.1:8000 --out <results> --checkpoint-id <id> "
          "(it says what is missing, and where it goes, before it connects)")
    return 0
