"""Third-party tools in virtual environments of their own, as a user installs them (their pins
clash with the harness's: LeRobot wants its own torch/torchvision pair, openpi-client its own
websockets). Each environment is made once under THAW_COMPAT_ENVS (default `.compat-envs/` in the
repository) and remade when its requirement list changes. A package that cannot be installed or
imported on this machine makes the calling test skip, with one line naming the package."""

import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / "compat"


def _torch_pair() -> list[str]:
    # a torch/torchvision pair that import together here (the CPU file of torch 2.13.0 has no
    # torchvision beside it): the same choice the machine notes give for a new venv
    return ["torch==2.9.1", "torchvision==0.24.1"] if platform.machine() == "aarch64" else [
        "torch==2.14.1", "torchvision==0.29.1"]


# name -> (requirements, import that proves the environment works)
ENVS = {
    # openpi-client's wheel imports typing_extensions without declaring it
    "openpi": (["openpi-client==0.1.2", "typing-extensions"], "from openpi_client import action_chunk_broker"),
    "lerobot": ([*_torch_pair(), "torchcodec==1.0.0", "lerobot-dataset==0.4.4"],
                "from ledataset.datasets.lerobot_dataset import LeRobotDataset; import torchcodec.decoders"),
    "optuna-dashboard": (["optuna-dashboard==0.21.0"], "import optuna_dashboard"),
    # vla-eval's own connection client, episode runner and result collector (the benchmarks' side)
    "vla-eval": (["vla-eval==0.8.0"], "from vla_eval.connection import Connection; import vla_eval.results.collector"),
    # the whole LeRobot (its trainer and dataset tools), as `pip install lerobot` gives it: pip resolves a
    # CUDA torch 2.10 with its nvidia-* wheels, about 8 GB; the first build takes about 20 minutes
    "lerobot-train": (["lerobot==0.4.4"], "import lerobot.scripts.lerobot_train, lerobot.scripts.lerobot_edit_dataset"),
}


def _free_disk(folder: Path) -> str:
    root = next((p for p in (folder, *folder.parents) if p.exists()), Path("/"))
    return f"{shutil.disk_usage(root).free / 2**30:.1f} GiB free under {root}"


def _cannot_install(folder: Path, requirement: str, why: str):
    # a half-made environment is removed: on a machine short of disk it would hold the space the
    # next tool's environment needs (a failed torch install leaves gigabytes)
    shutil.rmtree(folder, ignore_errors=True)
    pytest.skip(f"{requirement} cannot be installed here: {why} ({_free_disk(folder)})")


def compat_python(name: str) -> Path:
    """The python of the named tool's own environment (made on first use)."""
    requirements, probe = ENVS[name]
    folder = Path(os.environ.get("THAW_COMPAT_ENVS", ROOT / ".compat-envs")) / name
    python = folder / "bin" / "python"
    marker = folder / ".requirements"
    want = "\n".join(requirements)
    if not (python.exists() and marker.is_file() and marker.read_text() == want):
        shutil.rmtree(folder, ignore_errors=True)
        made = subprocess.run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", str(folder)],
                              capture_output=True, text=True, timeout=600)
        if made.returncode != 0:
            last = ((made.stderr or made.stdout).strip().splitlines() or [str(made.returncode)])[-1]
            _cannot_install(folder, requirements[-1], f"its virtual environment could not be made: {last}")
        # no wheel cache: the big environments' wheels would take their size on disk a second time
        out = subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-cache-dir", *requirements],
                             capture_output=True, text=True, timeout=1800)
        if out.returncode != 0:
            errors = [line for line in out.stderr.splitlines() if "ERROR" in line] or out.stderr.splitlines()[-1:]
            _cannot_install(folder, requirements[-1], errors[-1] if errors else str(out.returncode))
        marker.write_text(want)
    check = subprocess.run([str(python), "-c", probe], capture_output=True, text=True, timeout=300)
    if check.returncode != 0:
        last = (check.stderr.strip().splitlines() or ["?"])[-1]
        pytest.skip(f"{requirements[-1]} does not import here: {last}"
                    + (" (FFmpeg's shared libraries: bash .ci/compat-libs)" if "libav" in check.stderr else ""))
    return python


def run_script(python: Path, script: str, *args: str, timeout: float = 600, env: dict | None = None):
    """Run tests/compat/<script> with the tool's python; -> the parsed JSON of its last stdout line."""
    import json

    out = subprocess.run([str(python), str(SCRIPTS / script), *args], capture_output=True, text=True,
                         timeout=timeout, env={**os.environ, **(env or {})}, cwd=SCRIPTS)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])
