"""Adopting what a killed launcher left behind: jobs of an sbatch call whose ids never reached the journal.

The journal's open intent names the call: its token is in the job name, its keys are listed in
array order (task i is keys[i]). submitit writes each job's pickle into the top of the log folder
and moves it into the job's own folder once sbatch answers; a launcher killed in between leaves the
pickles where they were. The jobs were queued held, so none of them started without its pickle:
adopting moves the pickles, records the ids and releases the jobs, and the sweep goes on as if the
launcher had not been killed. A call SLURM knows nothing of submitted nothing: it is closed, its
pickles removed, and the next launch submits its nodes.

Adoption runs under the results root's submission lock (the one `launch` holds), so it never races
a launcher that is still recording its ids.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from sweeps.manifest import record_jobs, record_released, write_manifest
from sweeps.state import query_slurm


def named_jobs() -> dict[str, list[str]] | None:
    """job name -> its queued job ids (array tasks expanded, '123_4'); None if squeue cannot be read."""
    out = query_slurm(["squeue", "-h", "-r", "-o", "%i|%j"])
    if out is None:
        return None
    jobs: dict[str, list[str]] = {}
    for line in out.splitlines():
        jid, _, name = line.partition("|")
        jobs.setdefault(name.strip(), []).append(jid.strip())
    return jobs


def stray_pickles(folder: str) -> dict[str, Path]:
    """key -> pickle, for the submissions submitit wrote but did not move into a job's folder."""
    from submitit.core.utils import DelayedSubmission, JobPaths

    top = JobPaths.get_first_id_independent_folder(folder)
    out = {}
    for path in sorted(top.glob("*.pkl")) if top.is_dir() else []:
        try:
            key = getattr(DelayedSubmission.load(path).function, "key", None)
        except Exception:  # noqa: BLE001 - a torn or foreign pickle is not ours to adopt
            continue
        if key is not None:
            out[key] = path
    return out


def remove_strays(folder: str, keys: list[str], pickles: dict[str, Path] | None = None) -> None:
    """The pickles of these keys (`pickles`: what `stray_pickles` found, if already read) and submitit's
    stray submission files."""
    from submitit.core.utils import JobPaths

    for key, path in (stray_pickles(folder) if pickles is None else pickles).items():
        if key in keys:
            path.unlink(missing_ok=True)
    top = JobPaths.get_first_id_independent_folder(folder)
    for path in top.glob(".submission_file_*.sh") if top.is_dir() else []:
        if not path.is_symlink():  # a moved one is a symlink to the job's copy; a stray is a plain file
            path.unlink(missing_ok=True)


def adopt(manifest: dict[str, Any], manifest_path: str | Path) -> list[str]:
    """Close every open intent of the manifest; returns the keys whose jobs were adopted."""
    from submitit.core.utils import JobPaths

    from sweeps.slurm import release

    intents = manifest.get("intents") or {}
    if not intents:
        return []
    queued = named_jobs()
    if queued is None:  # the queue cannot be read: nothing can be concluded, try again next time
        return []
    adopted: list[str] = []
    for token, intent in list(intents.items()):
        if intent["jobs"] is not None:  # ids recorded, killed before the release
            release(intent["jobs"])
            record_released(manifest_path, manifest, token)
            continue
        ids = set(queued.get(intent["name"], []))
        if not ids:  # sbatch never queued it (killed before, or refused)
            remove_strays(intent["folder"], intent["keys"])
            record_released(manifest_path, manifest, token)
            continue
        array = next(iter(ids)).partition("_")[0]
        single = len(intent["keys"]) == 1 and array in ids
        pickles = stray_pickles(intent["folder"])
        records = {}
        now = time.time()
        for i, key in enumerate(intent["keys"]):
            job_id = array if single else f"{array}_{i}"
            if job_id not in ids:
                continue
            paths = JobPaths(intent["folder"], job_id=job_id, task_id=0)
            if not paths.submitted_pickle.is_file():
                if key not in pickles:  # nothing it could run: not adopted, the next launch submits the node
                    query_slurm(["scancel", job_id])
                    continue
                paths.move_temporary_file(pickles[key], "submitted_pickle")
            old = manifest["jobs"].get(key)
            if old:
                manifest["history"].append({"key": key, **old})
            records[key] = {"backend": "slurm", "job_id": job_id, "folder": intent["folder"], "submitted": now,
                            "attempt": (old or {}).get("attempt", 0) + 1, "adopted": True}
        manifest["jobs"].update(records)
        record_jobs(manifest_path, records, token, manifest)
        if records:
            release([array])
        remove_strays(intent["folder"], intent["keys"], pickles)  # the moved ones are gone already
        record_released(manifest_path, manifest, token)
        adopted += list(records)
    write_manifest(manifest_path, manifest)
    return adopted
