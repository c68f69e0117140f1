"""sweeps/cluster/start_slurm.sh starts its daemons holding none of the caller's open files.

The case that matters: `flock LOCK bash start_slurm.sh` (how a shared machine serialises heavy
commands). flock(1) hands its locked fd to the script; a daemon that inherits it keeps the lock held
after the script and flock have exited. The test restarts the daemons that are cheap to restart (one
slurmd, and slurmdbd when accounting is on) through the script under a held lock, then checks that
the lock is free once the caller is gone and that no daemon has the file open.
"""

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slurm
CLUSTER = Path(__file__).resolve().parents[1] / "sweeps" / "cluster"
ROOT = Path(os.environ.get("SLURM_TEST_ROOT") or Path(os.environ.get("TMPDIR", "/tmp")) / "slurm-test")


def _pid(name: str) -> int | None:
    f = ROOT / "run" / f"{name}.pid"
    try:
        pid = int(f.read_text().split()[0])
        os.kill(pid, 0)
        return pid
    except (OSError, ValueError, IndexError):
        return None


def _stop(pid: int) -> None:
    os.kill(pid, signal.SIGTERM)
    end = time.time() + 20
    while Path(f"/proc/{pid}").exists() and (Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0] != "Z"):
        assert time.time() < end, f"daemon {pid} ignored SIGTERM"
        time.sleep(0.1)


def _holds(pid: int, path: Path) -> bool:
    fds = Path(f"/proc/{pid}/fd")
    return any(os.path.realpath(fd) == str(path) for fd in fds.iterdir())


def test_daemons_started_under_a_callers_flock_do_not_keep_it(tmp_path):
    if _pid("slurmctld") is None:
        subprocess.run(["bash", str(CLUSTER / "start_slurm.sh")], check=True, timeout=300)
    accounting = _pid("slurmdbd") is not None
    restart = ["slurmd.node-rtx5090"] + (["slurmdbd"] if accounting else [])
    old = {}
    for name in restart:
        old[name] = _pid(name)
        assert old[name], f"{name} is not running: the cluster is not start_slurm.sh's default one"
        _stop(old[name])
    lock = tmp_path / "heavy.lock"
    env = {**os.environ, "ACCOUNTING": "1" if accounting else "0"}
    out = subprocess.run(["flock", str(lock), "bash", str(CLUSTER / "start_slurm.sh")], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    for name in restart:  # the script really started them again, under the lock
        new = _pid(name)
        assert new and new != old[name], (name, out.stdout)
        assert not _holds(new, lock), f"{name} (pid {new}) holds the caller's lock file open"
    free = subprocess.run(["flock", "-n", str(lock), "true"], timeout=10)
    assert free.returncode == 0, "the caller has exited but its flock is still held"
