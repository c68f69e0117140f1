"""SLURM backend: submit-and-exit through submitit.

Siblings (same stage, resources and parents) go out as one job array (`executor.batch()`);
stages are chained with `--dependency=afterok:<parent ids>` plus `--kill-on-invalid-dep=yes`,
so the children of a failed job leave the queue instead of pending forever. A parent that is
already done adds no dependency; a parent that failed keeps its children unsubmitted (blocked).
Training is requeued on preemption/timeout through StageCall.checkpoint (submitit's hook).
Each array is recorded in the manifest right after sbatch returns, with SIGINT/SIGTERM/SIGHUP
held off in between, so killing the launching shell cannot lose a submitted job.
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sweeps.graph import Node, job_log_folder, tidy_log_folder
from sweeps.manifest import nodes, record_jobs, write_manifest
from sweeps.spec import SpecError
from sweeps.stages import StageCall

RANK = {"cache": 0, "train": 1, "eval": 2, "aggregate": 3}


HELD = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextmanager
def signals_held():
    """Hold SIGINT/SIGTERM/SIGHUP off while an sbatch is in flight and its job ids are being recorded;
    one that arrived is delivered (with the handler it would have had) once the ids are on disk.

    A mask alone covers one thread: the kernel hands a process-directed signal to any thread that
    does not block it, and where the disposition is the default, that kills the process at once. So
    every signal also gets a Python handler that only notes it (Python runs handlers in the main thread,
    whichever thread the signal came to), and the main thread masks them, a mask that sbatch, which it
    forks, inherits: a Ctrl-C or a kill of the terminal's process group does not kill sbatch mid-submit."""
    arrived: list[int] = []
    main = threading.current_thread() is threading.main_thread()  # only the main thread sets handlers
    old_handlers = {s: signal.signal(s, lambda signum, frame: arrived.append(signum)) for s in HELD} if main else {}
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, set(HELD))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        for s, h in old_handlers.items():
            signal.signal(s, h)
        for s in dict.fromkeys(arrived):  # each once, in the order they came
            signal.raise_signal(s)


def executor_params(res: dict[str, Any], name: str, dep_ids: list[str],
                    settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """submitit parameters for one job (or array) of these resources; `settings` are the profile's."""
    settings = settings or {}
    params: dict[str, Any] = {"timeout_min": int(res.get("time_min", 60)), "cpus_per_task": int(res.get("cpus", 1)),
                              "slurm_job_name": name, "slurm_signal_delay_s": 30,
                              "slurm_array_parallelism": int(settings.get("array_parallelism", 256))}
    if settings.get("setup"):
        params["slurm_setup"] = list(settings["setup"])
    if res.get("partition"):
        params["slurm_partition"] = res["partition"]
    if res.get("constraint"):
        params["slurm_constraint"] = res["constraint"]
    if res.get("gres"):
        params["slurm_gres"] = res["gres"]
    elif res.get("gpus"):
        params["gpus_per_node"] = int(res["gpus"])
    if res.get("nodes"):
        params["nodes"] = int(res["nodes"])
    if res.get("tasks_per_node"):  # one process per task; TrainJob joins them into one process group
        params["tasks_per_node"] = int(res["tasks_per_node"])
    if res.get("mem_gb"):
        params["slurm_mem"] = f"{int(float(res['mem_gb']) * 1024)}M"
    if res.get("account"):
        params["slurm_account"] = res["account"]
    if res.get("qos"):
        params["slurm_qos"] = res["qos"]
    extra: dict[str, Any] = {}
    if dep_ids:
        extra["dependency"] = "afterok:" + ":".join(dep_ids)
        extra["kill-on-invalid-dep"] = "yes"
    if extra:
        params["slurm_additional_parameters"] = extra
    return params


def sibling_groups(todo: list[Node]) -> list[tuple[str, list[Node]]]:
    """Nodes that go out as one array (same stage, resources and parents), in pipeline order."""
    groups: dict[str, list[Node]] = {}
    for n in sorted(todo, key=lambda n: (RANK[n.stage], n.group, n.key)):
        groups.setdefault(n.group, []).append(n)
    return sorted(groups.items(), key=lambda g: (RANK[g[1][0].stage], g[0]))


def chunks(members: list[Node], size: int) -> list[list[Node]]:
    return [members[i:i + size] for i in range(0, len(members), size)]


def submit(manifest: dict[str, Any], root: str | Path, manifest_path: Path,
           states: dict[str, dict[str, Any]]) -> list[str]:
    """Submit every node not yet submitted whose parents are not failed; returns the submitted keys.

    Siblings go out as arrays of at most `max_array_size - 1` tasks (SLURM refuses an index at or
    above MaxArraySize); at most `max_jobs` of the sweep's jobs are queued at once (a later launch
    submits the rest). Each sbatch call's ids go to the append-only journal before the next call;
    the manifest is written once, at the end."""
    import submitit

    settings = manifest["profile"]
    folder = str(job_log_folder(root, manifest["sweep"]))
    chunk = max(1, int(settings.get("max_array_size", 1001)) - 1)
    room = int(settings.get("max_jobs", 5000)) - sum(s["state"] in ("pending", "running", "unknown")
                                                     for s in states.values())
    # failed nodes stay failed until `retry` clears them: launch never resubmits on its own
    todo = [n for n in nodes(manifest) if states[n.key]["state"] == "not-submitted"]
    submitted: list[str] = []
    for group, members in sibling_groups(todo):
        deps: list[str] = []
        ok = True
        for d in members[0].deps:  # siblings share their parents (the group key includes them)
            st = states[d]["state"]
            if st == "done":
                continue
            if st in ("pending", "running") and states[d]["job_id"]:
                deps.append(str(states[d]["job_id"]))
            else:
                ok = False  # a failed/blocked/unsubmitted parent: do not submit, status shows why
        if not ok:
            continue
        ex = submitit.AutoExecutor(folder=folder, cluster="slurm", slurm_max_num_timeout=int(settings.get("requeue", 3)))
        ex.update_parameters(**executor_params(members[0].resources, f"thaw-{manifest['sweep']}-{group}", deps,
                                               settings))
        for n in members:
            Path(n.done_file).parent.mkdir(parents=True, exist_ok=True)
        for part in chunks(members, chunk):
            part = part[:max(room, 0)]
            if not part:
                break
            with signals_held():
                try:
                    with ex.batch():
                        jobs = [ex.submit(StageCall(n.key, n.target, n.kwargs, n.done_file,
                                                    int(n.resources.get("cpus", 1)))) for n in part]
                except submitit.core.utils.FailedJobError as exc:  # what pre-flight could not foresee
                    lines = [x for x in str(exc).splitlines() if x.strip()]
                    reason = (lines[-1] if lines else "no reason given").split("error: ")[-1].strip()
                    raise SpecError(f"sbatch refused stage {part[0].stage}, slot {part[0].slot or '-'} "
                                    f"({len(part)} jobs; {len(submitted)} submitted before it are recorded): "
                                    f"{reason}") from None
                tidy_log_folder(Path(folder))
                now = time.time()
                records = {}
                for n, job in zip(part, jobs, strict=True):
                    old = manifest["jobs"].get(n.key)
                    if old:
                        manifest["history"].append({"key": n.key, **old})
                    records[n.key] = {"backend": "slurm", "job_id": job.job_id, "folder": folder, "submitted": now,
                                      "attempt": (old or {}).get("attempt", 0) + 1}
                    states[n.key] = {"state": "pending", "job_id": job.job_id, "log": None}
                    submitted.append(n.key)
                manifest["jobs"].update(records)
                record_jobs(manifest_path, records)
            room -= len(part)
    if submitted:
        write_manifest(manifest_path, manifest)
    return submitted


def cancel(manifest: dict[str, Any], states: dict[str, dict[str, Any]]) -> list[str]:
    import subprocess

    ids = [str(s["job_id"]) for s in states.values() if s["state"] in ("pending", "running") and s["job_id"]]
    if ids:
        subprocess.run(["scancel", *ids], check=False, timeout=60)
    return ids
