"""SLURM backend: submit-and-exit through submitit.

Jobs go out as job arrays (`executor.batch()`), stage by stage: the nodes of one role across cells
(every cell's training; every cell's evaluation for one seed and slot) form one array whose task i
waits for task i of its parents' arrays (`--dependency=aftercorr`); what cannot line up goes out
with its siblings (same stage, resources and parents) under `afterok:<parent ids>`. Both with
`--kill-on-invalid-dep=yes`, so the children of a failed job leave the queue instead of pending
forever. A parent that is already done adds no dependency; a parent that failed keeps its children
unsubmitted (blocked). Training is requeued on preemption/timeout through StageCall.checkpoint
(submitit's hook). Each call is queued held and released once its ids are in the journal, with
SIGINT/SIGTERM/SIGHUP held off in between, so killing the launching shell cannot lose a job, and a
SIGKILL leaves held jobs that the next launch or status adopts (sweeps.adopt).
"""

from __future__ import annotations

import signal
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sweeps.graph import Node, job_log_folder, tidy_log_folder
from sweeps.manifest import nodes, record_intent, record_jobs, record_released, write_manifest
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


def executor_params(res: dict[str, Any], name: str, dependency: str | None,
                    settings: dict[str, Any] | None = None, hold: bool = False) -> dict[str, Any]:
    """submitit parameters for one job (or array) of these resources; `settings` are the profile's;
    `hold`: queued held, to start once released."""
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
    extra: dict[str, Any] = {"hold": True} if hold else {}
    if dependency:
        extra["dependency"] = dependency
        extra["kill-on-invalid-dep"] = "yes"
    if extra:
        params["slurm_additional_parameters"] = extra
    return params


@dataclass
class Batch:
    """One sbatch call: its members (array task i is members[i]) and the dependency they share."""
    members: list[Node]
    dependency: str | None


def _live_parents(n: Node, states: dict[str, dict[str, Any]]) -> list[str] | None:
    """The job ids of a node's parents still to finish; None if a parent is neither done nor live."""
    ids = []
    for d in n.deps:
        st = states[d]["state"]
        if st == "done":
            continue
        if st in ("pending", "running") and states[d]["job_id"]:
            ids.append(str(states[d]["job_id"]))
        else:
            return None  # a failed/blocked/unsubmitted parent: do not submit, status shows why
    return ids


def _element(job_id: str) -> tuple[str, int] | None:
    """'123_4' -> ('123', 4): a task of an array; None for a plain job."""
    array, sep, index = job_id.partition("_")
    return (array, int(index)) if sep and index.isdigit() else None


def _role(n: Node) -> str:
    """What a node is within its cell (an evaluation's seed and slot): nodes of one role across cells
    form one array."""
    return n.key.split("/", 2)[2] if n.stage == "eval" else ""


def batches(todo: list[Node], states: dict[str, dict[str, Any]], chunk: int) -> list[Batch]:
    """One stage's submittable nodes as sbatch calls.

    A node whose live parents are all task i of their arrays becomes task i of an array with
    `aftercorr` on those arrays (task i starts once task i of each parent array succeeded; a failed
    parent task cancels only its own child): one array per role, resources and parent arrays,
    whatever the number of cells, so 10^4 cells evaluate in a few calls per slot, not one per cell.
    Nodes that cannot line up with their parents' indices (a parent that is one plain job, or a part
    of a stage resubmitted on its own) go out with their siblings (same group: stage, resources,
    parents) under `afterok` on the parents, cut below MaxArraySize."""
    from sweeps.cells import digest

    lined_up: dict[tuple, dict[int, tuple[Node, list[str]]]] = {}
    siblings: dict[str, list[tuple[Node, list[str]]]] = {}
    shapes: dict[tuple, str] = {}  # the digest of each distinct resources mapping, made once
    for n in sorted(todo, key=lambda n: n.key):
        ids = _live_parents(n, states)
        if ids is None:
            continue
        elements = [_element(i) for i in ids]
        if ids and all(elements) and len({e[1] for e in elements}) == 1:
            items = tuple(sorted((k, str(v)) for k, v in n.resources.items()))
            shape = shapes.get(items)
            if shape is None:
                shape = shapes[items] = digest(n.resources, 8)
            key = (_role(n), shape, tuple(sorted({e[0] for e in elements})))
            slots = lined_up.setdefault(key, {})
            if elements[0][1] not in slots:
                slots[elements[0][1]] = (n, ids)
                continue
        siblings.setdefault(n.group, []).append((n, ids))
    out: list[Batch] = []
    for (_, _, arrays), slots in sorted(lined_up.items()):
        k = 0
        while k in slots and k < chunk:  # array task i must be parent task i: indices 0..k-1 exactly
            k += 1
        if k > 1:
            out.append(Batch([slots[i][0] for i in range(k)], "aftercorr:" + ":".join(arrays)))
        for i in sorted(slots):
            if i >= k or k == 1:
                siblings.setdefault(slots[i][0].group, []).append(slots[i])
    for _, members in sorted(siblings.items()):
        members.sort(key=lambda m: m[0].key)
        deps = members[0][1]  # siblings share their parents (the group key includes them)
        for part in chunks(members, chunk):
            out.append(Batch([m[0] for m in part], "afterok:" + ":".join(deps) if deps else None))
    return out


def chunks(members: list, size: int) -> list[list]:
    return [members[i:i + size] for i in range(0, len(members), size)]


def submit(manifest: dict[str, Any], root: str | Path, manifest_path: Path,
           states: dict[str, dict[str, Any]]) -> list[str]:
    """Submit every node not yet submitted whose parents are not failed; returns the submitted keys.

    Stage by stage (a stage's arrays need their parents' job ids), in the calls `batches` makes; at
    most `max_jobs` of the sweep's jobs are queued at once (a later launch submits the rest). Each
    call is held (`--hold`) until its ids are in the journal, then released: a launcher killed at
    any point leaves at most held jobs that the journal's open intent names (sweeps.adopt). The
    manifest is written once, at the end."""
    import submitit

    settings = manifest["profile"]
    folder = str(job_log_folder(root, manifest["sweep"]))
    chunk = max(1, int(settings.get("max_array_size", 1001)) - 1)
    room = int(settings.get("max_jobs", 5000)) - sum(s["state"] in ("pending", "running", "unknown")
                                                     for s in states.values())
    # failed nodes stay failed until `retry` clears them: launch never resubmits on its own
    todo = [n for n in nodes(manifest) if states[n.key]["state"] == "not-submitted"]
    # a node retried after a failure was submitted before: its attempts count on from its history
    earlier: dict[str, int] = {}
    for h in manifest.get("history", []):
        earlier[h["key"]] = max(earlier.get(h["key"], 0), int(h.get("attempt", 1)))
    submitted: list[str] = []
    for stage in RANK:
        for batch in batches([n for n in todo if n.stage == stage], states, chunk):
            part = batch.members[:max(room, 0)]  # a prefix: array task i stays its parents' task i
            if not part:
                break
            first = part[0]
            token = uuid.uuid4().hex[:10]
            name = f"thaw-{manifest['sweep']}-{'-'.join(filter(None, (stage, _role(first))))}-{token}"
            ex = submitit.AutoExecutor(folder=folder, cluster="slurm",
                                       slurm_max_num_timeout=int(settings.get("requeue", 3)))
            ex.update_parameters(**executor_params(first.resources, name, batch.dependency, settings,
                                                   hold=True))
            for n in part:
                Path(n.done_file).parent.mkdir(parents=True, exist_ok=True)
            with signals_held():
                record_intent(manifest_path, manifest, token, name, folder, [n.key for n in part])
                try:
                    with ex.batch():
                        jobs = [ex.submit(StageCall(n.key, n.target, n.kwargs, n.done_file,
                                                    int(n.resources.get("cpus", 1)))) for n in part]
                except submitit.core.utils.FailedJobError as exc:  # what pre-flight could not foresee
                    lines = [x for x in str(exc).splitlines() if x.strip()]
                    reason = (lines[-1] if lines else "no reason given").split("error: ")[-1].strip()
                    record_released(manifest_path, manifest, token)  # nothing was queued
                    raise SpecError(f"sbatch refused stage {first.stage}, slot {first.slot or '-'} "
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
                                      "attempt": (old or {}).get("attempt", earlier.get(n.key, 0)) + 1}
                    states[n.key] = {"state": "pending", "job_id": job.job_id, "log": None}
                    submitted.append(n.key)
                manifest["jobs"].update(records)
                record_jobs(manifest_path, records, token, manifest)
                release(sorted({str(j.job_id).partition("_")[0] for j in jobs}))
                record_released(manifest_path, manifest, token)
            room -= len(part)
    if submitted:
        write_manifest(manifest_path, manifest)
    return submitted


def release(array_ids: list[str]) -> None:
    """Let held jobs start. A failure is loud: held jobs never run, and the journal's open intent
    says which to release (the next launch or status retries)."""
    import subprocess

    out = subprocess.run(["scontrol", "release", *array_ids], capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        raise SpecError(f"scontrol release {' '.join(array_ids)} failed: "
                        f"{(out.stderr or out.stdout).strip().splitlines()[-1:] or ['no reason given']}; "
                        "`thaw sweep status` releases them once SLURM answers")


def cancel(manifest: dict[str, Any], states: dict[str, dict[str, Any]]) -> list[str]:
    import subprocess

    # a job borrowed from another sweep of the root (sweeps.ledger) is that sweep's to cancel
    ids = [str(s["job_id"]) for k, s in states.items() if s["state"] in ("pending", "running") and s["job_id"]
           and not manifest["jobs"].get(k, {}).get("owner")]
    if ids:
        subprocess.run(["scancel", *ids], check=False, timeout=60)
    return ids
