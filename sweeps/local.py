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
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.io import atomic_write_json
from harness.results import read_json
from sweeps.graph import job_log_folder, sweep_paths, tidy_log_folder
from sweeps.manifest import nodes, read_manifest
from sweeps.stages import StageCall
from sweeps.state import local_job_alive, node_states, pid_alive, process_started, runner_state_path

POLL_S = 0.2
# how long `launch` watches a new runner for a start-up failure (a missing extra, a broken install)
FIRST_JOB_WAIT_S = 60.0


def start_runner(root: str | Path, sweep: str) -> int | None:
    """Start the runner unless one is alive; returns the new runner's pid (None if one runs)."""
    p = sweep_paths(root, sweep)
    rpath = p["state"] / "local_runner.json"
    if rpath.is_file() and pid_alive(read_json(rpath).get("pid")):
        return None
    p["logs"].mkdir(parents=True, exist_ok=True)
    log = open(p["logs"] / "runner.log", "a")
    # -P: the working directory stays off sys.path, so a results root there named like a package
    # (`--root sweeps`, whose `state/` folder would shadow sweeps.state) cannot stand in for the project
    proc = subprocess.Popen([sys.executable, "-P", "-m", "sweeps.local", str(Path(root).resolve()), sweep],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, cwd=os.getcwd())
    # claim the sweep for the new runner now, so a launch right after this one sees it alive
    state = read_json(rpath) if rpath.is_file() else {"jobs": {}}
    atomic_write_json(rpath, {**state, "pid": proc.pid})
    wait_first_job(proc, rpath, p["logs"] / "runner.log")
    return proc.pid


def wait_first_job(proc: subprocess.Popen, rpath: Path, log: Path, wait_s: float = FIRST_JOB_WAIT_S) -> None:
    """Return once the new runner is past its start-up (imports done, the sweep opened: it records
    runner_started), has exited cleanly, or has outlived `wait_s`; a runner that died first is a
    failed launch, reported with its log's last line (a sweep that reports itself submitted while
    nothing will ever run is worse than an error). Failures of the jobs it then starts are the jobs'
    records (`thaw sweep status`)."""
    t0 = time.time()
    while time.time() - t0 < wait_s:
        code = proc.poll()
        if code is not None:
            if code != 0:
                lines = [x for x in log.read_text(errors="replace").splitlines() if x.strip()] if log.is_file() else []
                last = lines[-1].strip() if lines else "(empty log)"
                raise ThawError(f"the local runner exited with code {code} before its first job: {last} "
                                f"(log: {log})")
            return
        if rpath.is_file() and float(read_json(rpath).get("runner_started") or 0) >= t0 - 1:
            return
        time.sleep(POLL_S)


def run(root: str | Path, sweep: str) -> int:
    import submitit

    p = sweep_paths(root, sweep)
    manifest = read_manifest(p["manifest"])
    rpath = runner_state_path(manifest, root)
    state: dict[str, Any] = read_json(rpath) if rpath.is_file() else {"jobs": {}}
    if pid_alive(state.get("pid")) and state.get("pid") != os.getpid():
        return 0  # another runner is alive: it owns the sweep
    state["pid"] = os.getpid()
    state["runner_started"] = time.time()  # past its imports: what `launch` waits for (wait_first_job)
    atomic_write_json(rpath, state)
    logs = job_log_folder(root, sweep)
    ex = submitit.LocalExecutor(folder=str(logs))
    live: dict[str, Any] = {}  # key -> submitit LocalJob started by this runner
    exiting: list[Any] = []  # finished jobs whose processes are still exiting (kept referenced)
    while True:
        manifest = read_manifest(p["manifest"])
        cap = int(manifest["profile"].get("max_parallel", 2))
        if manifest.get("cancelled"):  # `cancel` stops the jobs (and says which) once this runner is gone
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
            # a job of several tasks (data-parallel training, a sharded cache) runs them as processes
            ex.update_parameters(timeout_min=int(n.resources.get("time_min", 60)),
                                 tasks_per_node=int(n.resources.get("tasks_per_node", 1)))
            job = ex.submit(StageCall(n.key, n.target, n.kwargs, n.done_file, int(n.resources.get("cpus", 1))))
            live[n.key] = job
            state["jobs"][n.key] = {"status": "running", "job_id": int(job.job_id), "started": time.time(),
                                    "created": process_started(job.job_id), "folder": str(logs),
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


def cancel(manifest: dict[str, Any], root: str | Path, wait_s: float = 10.0) -> list[str]:
    """Stop the sweep's runner and every local job it (or a dead runner) left running; returns what it
    stopped, as "KEY (pid N)". The manifest's cancelled flag is already set, so a live runner stops
    starting jobs and exits within a poll.

    A submitit local job is a controller process (the recorded pid) running the task. The task ignores
    SIGTERM (submitit's handler only logs "Bypassing signal SIGTERM") and the controller merely forwards
    it, so SIGTERM stops nothing; SIGINT is what submitit's own LocalJob.cancel sends: the controller
    then interrupts its tasks and SIGKILLs them after a second. Whatever of the job's process tree is
    still alive after `wait_s` is SIGKILLed, so cancel returns with nothing of the sweep running."""
    import psutil

    rpath = runner_state_path(manifest, root)
    if not rpath.is_file():
        return []
    runner = read_json(rpath).get("pid")
    end = time.time() + wait_s
    while pid_alive(runner) and time.time() < end:
        time.sleep(POLL_S)
    if pid_alive(runner):  # a runner that missed the flag must not start anything more
        os.kill(int(runner), signal.SIGKILL)
    state = read_json(rpath)  # as the runner left it
    victims: dict[str, list[psutil.Process]] = {}
    for key, rec in state.get("jobs", {}).items():
        if rec.get("status") == "running" and local_job_alive(rec):
            try:
                proc = psutil.Process(int(rec["job_id"]))
                victims[key] = [proc, *proc.children(recursive=True)]
                proc.send_signal(signal.SIGINT)
            except psutil.NoSuchProcess:
                continue
    procs = [p for tree in victims.values() for p in tree]
    _, alive = psutil.wait_procs(procs, timeout=max(end - time.time(), 3.0))
    for p in alive:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(alive, timeout=5)
    now = time.time()
    for key in victims:
        state["jobs"][key].update(status="cancelled", ended=now)
    state["pid"] = None
    atomic_write_json(rpath, state)
    return [f"{key} (pid {state['jobs'][key]['job_id']})" for key in sorted(victims)]


def main(argv: list[str]) -> int:
    try:
        return run(argv[0], argv[1])
    except ModuleNotFoundError as exc:
        from harness.cli.extras import missing_extra

        line = missing_extra(exc)
        if line is None:
            raise
        print(f"thaw sweep runner: error: {line}", file=sys.stderr, flush=True)  # the log's last line
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
