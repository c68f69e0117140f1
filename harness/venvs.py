"""Separate virtual environments for benchmarks whose pins conflict with the harness's own
(`thaw env libero`, `thaw env robocasa-gr1`): each gets its packages plus this project
installed with --no-deps, so its client can import harness code without the harness stack."""

from __future__ import annotations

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
