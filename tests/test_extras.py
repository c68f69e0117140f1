"""A bare install: every verb whose extra is absent says, in one line, which extra to install.

A module is made missing the way a bare install has it missing: a meta-path finder (installed by a
sitecustomize on PYTHONPATH, so the `thaw` process and everything it starts see it) refuses it."""

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from harness.cli.extras import EXTRAS, install_line

ROOT = Path(__file__).resolve().parents[1]
THAW = [sys.executable, "-m", "harness.cli"]
# distributions whose import name differs from the distribution's
IMPORT_NAME = {"flash-linear-attention": "fla", "causal-conv1d": "causal_conv1d"}

BLOCKER = '''import importlib.abc, os, sys
BLOCK = set(filter(None, os.environ.get("THAW_BLOCK_MODULES", "").split(",")))
class _Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
sys.meta_path.insert(0, _Blocker())
'''


def test_table_lists_what_pyproject_extras_require():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for extra, modules in EXTRAS.items():
        names = {re.split(r"[\[<>=;]", r)[0].strip() for r in extras[extra]}
        assert set(modules) == {IMPORT_NAME.get(n, n.replace("-", "_")) for n in names}, extra


@pytest.fixture
def bare(tmp_path):
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "sitecustomize.py").write_text(BLOCKER)

    def run(extra, *argv, modules=None):
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), str(ROOT)]),
               "THAW_BLOCK_MODULES": ",".join(modules or EXTRAS[extra])}
        return subprocess.run([*THAW, *argv], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)

    return run


@pytest.mark.parametrize("extra,argv", [
    ("serve", ["serve", "no-such-policy"]),
    ("sweep", ["search", "tiny-lambda", "--root", "search"]),
    ("analysis", ["tables", "--results", "results", "--out", "tables"]),
    ("sim", ["data", "generate", "--out", "ds", "--episodes", "1"]),
])
def test_missing_extra_is_one_line_naming_it(bare, extra, argv):
    proc = bare(extra, *argv)
    assert proc.returncode == 2, proc.stderr[-2000:]
    errors = re.findall(r"thaw: error: (.*)", proc.stderr)  # a progress bar may share its line
    assert len(errors) == 1 and errors[0].endswith(install_line(extra)), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def test_sweep_launch_fails_when_its_runner_dies_before_the_first_job(bare, tmp_path):
    proc = bare("sweep", "sweep", "launch", "tiny-lambda", "--root", "sweeps", modules=["submitit"])
    assert proc.returncode == 2, proc.stdout + proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "runner exited with code 2 before its first job" in line and install_line("sweep") in line, line
    assert "runner.log" in line


def test_missing_module_no_extra_brings_keeps_its_traceback(bare):
    proc = bare("serve", "serve", "no-such-policy", modules=["numpy"])
    assert proc.returncode == 1 and "Traceback" in proc.stderr


def test_license_is_declared_and_shipped():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
