"""The state of every node: done | running | pending | failed | blocked | cancelled | unknown | not-submitted.

Read from the disk (done markers), the manifest (submissions, retries) and the backend (SLURM's
queue, then its accounting for what the queue lacks; the local runner's state file), never from a
launcher's memory, so any shell can ask. A SLURM job whose state neither squeue nor sacct can tell
is `unknown`: never called failed, never resubmitted.
"""

from __future__ import annotations

import os
import subprocess
import time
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


def process_started(pid: int | None) -> float | None:
    """The start time of a live process (None if there is none): a pid and this time name one process,
    so a pid the system reused for something else is not taken for a job."""
    import psutil

    try:
        return psutil.Process(int(pid)).create_time() if pid else None
    except (psutil.Error, ValueError):
        return None


def local_job_alive(rec: dict[str, Any]) -> bool:
    """The local job of a runner record still runs (its controller pid alive, and the same process)."""
    if not pid_alive(rec.get("job_id")):
        return False
    started = process_started(rec.get("job_id"))
    return rec.get("created") is None or (started is not None and abs(started - rec["created"]) < 1.0)


def local_job_errored(rec: dict[str, Any]) -> bool:
    """submitit writes a job's result file when the job returns or raises; a stage that returned wrote its
    done marker first, so a result file without a done marker is an error. No result file: the job was
    killed (with its runner's process group, by a reboot or the OOM killer) and nothing ran to the end."""
    from submitit.core.utils import JobPaths

    folder = rec.get("folder")
    return bool(folder) and JobPaths(folder, job_id=str(rec["job_id"]), task_id=0).result_pickle.is_file()


# SLURM job states -> ours, for a job SLURM still holds (squeue) or has on record (sacct)
SLURM_LIVE = {"RUNNING": "running", "COMPLETING": "running", "CONFIGURING": "running", "STOPPED": "running",
              "SUSPENDED": "running", "RESIZING": "running", "SIGNALING": "running", "STAGE_OUT": "running",
              "PENDING": "pending", "REQUEUED": "pending", "REQUEUE_HOLD": "pending", "REQUEUE_FED": "pending",
              "SPECIAL_EXIT": "pending", "RESV_DEL_HOLD": "pending"}
QUERY_TRIES = 3  # a controller busy for a moment (a timed-out RPC) answers the next call


def query_slurm(cmd: list[str], timeout: float = 30) -> str | None:
    """stdout of a SLURM query, retried on a transient failure; None when it keeps failing."""
    for attempt in range(QUERY_TRIES):
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
            if out.returncode == 0:
                return out.stdout
        except FileNotFoundError:
            return None
        except subprocess.TimeoutExpired:
            pass
        if attempt + 1 < QUERY_TRIES:
            time.sleep(0.5 * (attempt + 1))
    return None


def squeue_states() -> dict[str, str] | None:
    """job id (array elements expanded, '123_4') -> SLURM state, for this user's queued jobs;
    None when squeue cannot be read (then nothing may be concluded from a job's absence)."""
    out = query_slurm(["squeue", "-h", "-r", "-o", "%i|%T"])
    if out is None:
        return None
    states = {}
    for line in out.splitlines():
        jid, _, st = line.partition("|")
        states[jid.strip()] = st.strip()
    return states


def sacct_states(job_ids: list[str]) -> dict[str, str] | None:
    """job id -> SLURM state from the accounting record (finished jobs too, which squeue forgets);
    None without accounting or when sacct keeps failing."""
    states: dict[str, str] = {}
    for i in range(0, len(job_ids), 200):
        out = query_slurm(["sacct", "-n", "-P", "-X", "-o", "JobID,State", "-j", ",".join(job_ids[i:i + 200])])
        if out is None:
            return None
        for line in out.splitlines():
            jid, _, st = line.partition("|")
            states[jid.strip()] = st.split()[0] if st.strip() else ""  # "CANCELLED by 0"
    return states


def slurm_log(folder: str, job_id: str) -> str:
    from submitit.core.utils import JobPaths

    return str(JobPaths(folder, job_id=job_id, task_id=0).stderr)


class DoneMarkers:
    """Which done markers exist, each folder listed once: a 10^4-cell sweep's status asks about 6 x 10^4
    markers in two folders, and one listing per folder is far cheaper than a stat per marker."""

    def __init__(self):
        self._names: dict[str, set[str]] = {}

    def __call__(self, done_file: str) -> bool:
        folder, _, name = str(done_file).rpartition("/")
        if folder not in self._names:
            try:
                self._names[folder] = set(os.listdir(folder))
            except OSError:
                self._names[folder] = set()
        return name in self._names[folder]


def node_states(manifest: dict[str, Any], root: str | Path) -> dict[str, dict[str, Any]]:
    """key -> {"state", "job_id", "log"} for every node of the manifest."""
    from sweeps.manifest import nodes

    is_done = DoneMarkers()
    backend = manifest["profile"]["backend"]
    retried = manifest.get("retried", {})
    queue: dict[str, str] | None = {}
    acct: dict[str, str] | None = {}
    if backend == "slurm" and manifest.get("jobs"):
        queue = squeue_states()
        # what the queue lacks (finished, or the queue unreadable) is looked up in the accounting
        open_ids = [str(j["job_id"]) for k, j in manifest["jobs"].items()
                    if k in manifest["nodes"] and not is_done(manifest["nodes"][k]["done_file"])]
        missing = [i for i in open_ids if queue is None or i not in queue]
        acct = sacct_states(missing) if missing else {}
    runner: dict[str, Any] = {}
    rpath = runner_state_path(manifest, root)
    if backend == "local" and rpath.is_file():
        runner = read_json(rpath)
    runner_alive = pid_alive(runner.get("pid"))
    out: dict[str, dict[str, Any]] = {}
    for n in nodes(manifest):  # manifest order is topological: parents are decided first
        out[n.key] = _state(n, manifest, queue, acct, runner, runner_alive, retried, out, is_done)
    return out


def _state(n: Node, manifest, queue, acct, runner, runner_alive, retried, decided, is_done) -> dict[str, Any]:
    if is_done(n.done_file):
        return {"state": "done", "job_id": manifest["jobs"].get(n.key, {}).get("job_id"), "log": None}
    job = manifest["jobs"].get(n.key)
    if manifest.get("cancelled") and job is not None:
        return {"state": "cancelled", "job_id": job.get("job_id"), "log": None}
    if manifest["profile"]["backend"] == "slurm" and job is not None:
        jid = str(job["job_id"])
        log = slurm_log(job["folder"], jid)
        st = (queue or {}).get(jid)
        if st is not None:  # in the queue: running, or waiting (PENDING, REQUEUED, ...)
            return {"state": SLURM_LIVE.get(st, "pending"), "job_id": job["job_id"], "log": log}
        recorded = (acct or {}).get(jid)
        if recorded in SLURM_LIVE:  # the queue could not say, the accounting knows it is live
            return {"state": SLURM_LIVE[recorded], "job_id": job["job_id"], "log": log}
        if queue is None and not recorded:  # neither squeue nor sacct could say: not a failure
            return {"state": "unknown", "job_id": job["job_id"], "log": log}
        if any(decided[d]["state"] in ("failed", "blocked") for d in n.deps):
            return {"state": "blocked", "job_id": job["job_id"], "log": None}  # killed: its parent failed
        return {"state": "failed", "job_id": job["job_id"], "log": log}
    if manifest["profile"]["backend"] == "local":
        rec = runner.get("jobs", {}).get(n.key)
        if rec is not None and rec.get("ended", rec.get("started", 0)) >= retried.get(n.key, 0):
            if rec["status"] == "failed":
                return {"state": "failed", "job_id": rec.get("job_id"), "log": rec.get("log")}
            if rec["status"] == "running" and local_job_alive(rec):
                return {"state": "running", "job_id": rec.get("job_id"), "log": rec.get("log")}
            if rec["status"] == "running" and local_job_errored(rec):  # it raised, and no runner recorded it
                return {"state": "failed", "job_id": rec.get("job_id"), "log": rec.get("log")}
            # killed before it finished, or stopped by `cancel`: it is still to do, and a launch runs it
            # again (training resumes from its last checkpoint); no `retry` needed
            if rec["status"] in ("running", "cancelled") and manifest.get("cancelled"):
                return {"state": "cancelled", "job_id": rec.get("job_id"), "log": rec.get("log")}
    if any(decided[d]["state"] in ("failed", "blocked", "cancelled") for d in n.deps):
        return {"state": "blocked", "job_id": None, "log": None}
    if manifest["profile"]["backend"] == "local" and runner_alive:
        return {"state": "pending", "job_id": None, "log": None}
    return {"state": "not-submitted", "job_id": None, "log": None}
