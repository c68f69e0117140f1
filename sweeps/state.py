"""The state of every node: done | running | pending | failed | blocked | cancelled | not-submitted.

Read from the disk (done markers), the manifest (submissions, retries) and the backend (squeue
for SLURM, the local runner's state file), never from a launcher's memory, so any shell can ask.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any

from harness.results import read_json
from sweeps.graph import Node, sweep_paths

LIVE = ("running", "pending")


def runner_state_path(manifest: dict[str, Any], root: str | Path) -> Path:
    return sweep_paths(root, manifest["sweep"])["state"] / "local_runner.json"


def pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, PermissionError, ValueError):
        return False
    try:  # a zombie (exited, not yet reaped) is not alive
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0] != "Z"
    except OSError:
        return True


def squeue_states() -> dict[str, str]:
    """job id (array elements expanded, '123_4') -> SLURM state, for this user's queued jobs."""
    try:
        out = subprocess.run(["squeue", "-h", "-r", "-o", "%i|%T"], capture_output=True, text=True, timeout=30)
    except (FileNotFoundError, subprocess.TimeoutExpired):
        return {}
    states = {}
    for line in out.stdout.splitlines():
        jid, _, st = line.partition("|")
        states[jid.strip()] = st.strip()
    return states


def slurm_log(folder: str, job_id: str) -> str:
    from submitit.core.utils import JobPaths

    return str(JobPaths(folder, job_id=job_id, task_id=0).stderr)


def node_states(manifest: dict[str, Any], root: str | Path) -> dict[str, dict[str, Any]]:
    """key -> {"state", "job_id", "log"} for every node of the manifest."""
    from sweeps.manifest import nodes

    backend = manifest["profile"]["backend"]
    retried = manifest.get("retried", {})
    queue = squeue_states() if backend == "slurm" and manifest.get("jobs") else {}
    runner: dict[str, Any] = {}
    rpath = runner_state_path(manifest, root)
    if backend == "local" and rpath.is_file():
        runner = read_json(rpath)
    runner_alive = pid_alive(runner.get("pid"))
    out: dict[str, dict[str, Any]] = {}
    for n in nodes(manifest):  # manifest order is topological: parents are decided first
        out[n.key] = _state(n, manifest, queue, runner, runner_alive, retried, out)
    return out


def _state(n: Node, manifest, queue, runner, runner_alive, retried, decided) -> dict[str, Any]:
    if Path(n.done_file).is_file():
        return {"state": "done", "job_id": manifest["jobs"].get(n.key, {}).get("job_id"), "log": None}
    job = manifest["jobs"].get(n.key)
    if manifest.get("cancelled") and job is not None:
        return {"state": "cancelled", "job_id": job.get("job_id"), "log": None}
    if manifest["profile"]["backend"] == "slurm" and job is not None:
        st = queue.get(str(job["job_id"]))
        log = slurm_log(job["folder"], str(job["job_id"]))
        if st in ("RUNNING", "COMPLETING", "CONFIGURING", "STOPPED", "SUSPENDED"):
            return {"state": "running", "job_id": job["job_id"], "log": log}
        if st is not None:  # PENDING, REQUEUED, REQUEUE_HOLD, ...
            return {"state": "pending", "job_id": job["job_id"], "log": log}
        if any(decided[d]["state"] in ("failed", "blocked") for d in n.deps):
            return {"state": "blocked", "job_id": job["job_id"], "log": None}  # killed: its parent failed
        return {"state": "failed", "job_id": job["job_id"], "log": log}
    if manifest["profile"]["backend"] == "local":
        rec = runner.get("jobs", {}).get(n.key)
        if rec is not None and rec.get("ended", rec.get("started", 0)) >= retried.get(n.key, 0):
            if rec["status"] == "failed":
                return {"state": "failed", "job_id": rec.get("job_id"), "log": rec.get("log")}
            if rec["status"] == "running" and pid_alive(rec.get("job_id")):
                return {"state": "running", "job_id": rec.get("job_id"), "log": rec.get("log")}
            if rec["status"] == "running":  # the process is gone and left no done marker
                return {"state": "failed", "job_id": rec.get("job_id"), "log": rec.get("log")}
    if any(decided[d]["state"] in ("failed", "blocked", "cancelled") for d in n.deps):
        return {"state": "blocked", "job_id": None, "log": None}
    if manifest["profile"]["backend"] == "local" and runner_alive:
        return {"state": "pending", "job_id": None, "log": None}
    return {"state": "not-submitted", "job_id": None, "log": None}
