"""Local backend: a detached runner process that feeds submitit's LocalExecutor at most
`max_parallel` jobs at a time (LocalExecutor itself starts everything at once).

`launch` starts the runner in its own session and returns, so closing or killing the launching
shell does not stop the sweep. The runner records each job (pid, log, outcome) in
state/local_runner.json (atomic); a new runner adopts jobs a dead one left running, waiting on
their pids instead of starting them twice. It exits when nothing is running or ready.

    python -m sweeps.local ROOT SWEEP
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from harness.io import atomic_write_json
from harness.results import read_json
from sweeps.graph import job_log_folder, sweep_paths, tidy_log_folder
from sweeps.manifest import nodes, read_manifest
from sweeps.stages import StageCall
from sweeps.state import node_states, pid_alive, runner_state_path

POLL_S = 0.2


def start_runner(root: str | Path, sweep: str) -> int | None:
    """Start the runner unless one is alive; returns the new runner's pid (None if one runs)."""
    p = sweep_paths(root, sweep)
    rpath = p["state"] / "local_runner.json"
    if rpath.is_file() and pid_alive(read_json(rpath).get("pid")):
        return None
    p["logs"].mkdir(parents=True, exist_ok=True)
    log = open(p["logs"] / "runner.log", "a")
    proc = subprocess.Popen([sys.executable, "-m", "sweeps.local", str(Path(root).resolve()), sweep],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, cwd=os.getcwd())
    # claim the sweep for the new runner now, so a launch right after this one sees it alive
    state = read_json(rpath) if rpath.is_file() else {"jobs": {}}
    atomic_write_json(rpath, {**state, "pid": proc.pid})
    return proc.pid


def run(root: str | Path, sweep: str) -> int:
    import submitit

    p = sweep_paths(root, sweep)
    manifest = read_manifest(p["manifest"])
    rpath = runner_state_path(manifest, root)
    state: dict[str, Any] = read_json(rpath) if rpath.is_file() else {"jobs": {}}
    if pid_alive(state.get("pid")) and state.get("pid") != os.getpid():
        return 0  # another runner is alive: it owns the sweep
    state["pid"] = os.getpid()
    atomic_write_json(rpath, state)
    logs = job_log_folder(root, sweep)
    ex = submitit.LocalExecutor(folder=str(logs))
    live: dict[str, Any] = {}  # key -> submitit LocalJob started by this runner
    exiting: list[Any] = []  # finished jobs whose processes are still exiting (kept referenced)
    while True:
        manifest = read_manifest(p["manifest"])
        cap = int(manifest["profile"].get("max_parallel", 2))
        if manifest.get("cancelled"):
            for job in live.values():
                job.cancel(check=False)
            break
        changed = False
        for key, job in list(live.items()):
            # the done marker frees the slot at once: submitit's local process takes seconds to exit
            if Path(manifest["nodes"][key]["done_file"]).is_file():
                state["jobs"][key].update(status="done", ended=time.time())
                exiting.append(live.pop(key))
                changed = True
            elif job.done():
                exc = job.exception()
                rec = state["jobs"][key]
                rec.update(status="failed" if exc is not None else "done", ended=time.time(),
                           error=None if exc is None else str(exc).strip().splitlines()[-1][:300])
                del live[key]
                changed = True
        states = node_states(manifest, root)
        adopted = [k for k, s in states.items() if s["state"] == "running" and k not in live]
        ready = [n for n in nodes(manifest)
                 if states[n.key]["state"] in ("pending", "not-submitted")
                 and all(states[d]["state"] == "done" for d in n.deps)]
        while ready and len(live) + len(adopted) < cap:
            n = ready.pop(0)
            Path(n.done_file).parent.mkdir(parents=True, exist_ok=True)
            ex.update_parameters(timeout_min=int(n.resources.get("time_min", 60)))
            job = ex.submit(StageCall(n.key, n.target, n.kwargs, n.done_file, int(n.resources.get("cpus", 1))))
            live[n.key] = job
            state["jobs"][n.key] = {"status": "running", "job_id": int(job.job_id), "started": time.time(),
                                    "log": str(job.paths.stderr)}
            changed = True
        if changed:
            atomic_write_json(rpath, state)
        tidy_log_folder(logs)
        if not live and not adopted and not ready:
            break
        time.sleep(POLL_S)
    tidy_log_folder(logs)
    state["pid"] = None
    atomic_write_json(rpath, state)
    return 0


def cancel(manifest: dict[str, Any], root: str | Path) -> int:
    """Stop the runner (it cancels its jobs when it sees the flag) and any job a dead runner left."""
    import signal

    rpath = runner_state_path(manifest, root)
    if not rpath.is_file():
        return 0
    state = read_json(rpath)
    n = 0
    for rec in state.get("jobs", {}).values():
        if rec.get("status") == "running" and pid_alive(rec.get("job_id")):
            os.kill(int(rec["job_id"]), signal.SIGTERM)
            n += 1
    return n


if __name__ == "__main__":
    sys.exit(run(sys.argv[1], sys.argv[2]))
