"""The results root's ledger of submitted shared jobs: which SLURM job is producing a shared output.

Caches, trainings and evaluations are content-addressed (sweeps.graph): a node planned by two
sweeps is one output under the root. A sweep records each such job it submits here (one JSON line:
key, job id, sweep, log folder), under the root's submission lock. A sweep launched while another
one's job for the same node is still queued or running borrows that job: it depends on it instead
of submitting its own, and `status` shows it as that job. Aggregates are per sweep and never shared.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sweeps.graph import shared_state_dir
from sweeps.state import LIVE, node_states

SHARED_STAGES = ("cache", "train", "eval")


def ledger_path(root: str | Path) -> Path:
    return shared_state_dir(root) / "jobs.jsonl"


def read_ledger(root: str | Path) -> dict[str, dict[str, Any]]:
    """key -> the last job a sweep submitted for it."""
    path = ledger_path(root)
    out: dict[str, dict[str, Any]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:  # a line torn by a kill mid-append
                continue
            out[entry["key"]] = entry
    return out


def borrow_shared_jobs(manifest: dict[str, Any], root: str | Path) -> dict[str, dict[str, Any]]:
    """Point the manifest's unsubmitted, unfinished shared nodes at another sweep's job for them where
    that job is live (or SLURM cannot say); returns the node states with them."""
    ledger = read_ledger(root)
    borrowed = []
    for key, node in manifest["nodes"].items():
        entry = ledger.get(key)
        if (node["stage"] not in SHARED_STAGES or entry is None or entry["sweep"] == manifest["sweep"]
                or key in manifest["jobs"] or Path(node["done_file"]).is_file()
                or manifest.get("retried", {}).get(key, 0) > entry["submitted"]):
            continue
        manifest["jobs"][key] = {"backend": "slurm", "job_id": entry["job_id"], "folder": entry["folder"],
                                 "submitted": entry["submitted"], "attempt": 0, "owner": entry["sweep"]}
        borrowed.append(key)
    states = node_states(manifest, root)
    stale = [k for k in borrowed if states[k]["state"] not in (*LIVE, "unknown", "done")]
    for key in stale:  # the other sweep's job ended without the output: this sweep submits its own
        del manifest["jobs"][key]
    return node_states(manifest, root) if stale else states


def lend_shared_jobs(manifest: dict[str, Any], root: str | Path, submitted: list[str]) -> None:
    """Record the shared nodes this launch submitted, for any later sweep of the same root."""
    lines = []
    for key in submitted:
        if manifest["nodes"][key]["stage"] in SHARED_STAGES:
            job = manifest["jobs"][key]
            lines.append(json.dumps({"key": key, "job_id": job["job_id"], "sweep": manifest["sweep"],
                                     "folder": job["folder"], "submitted": job["submitted"]}))
    if not lines:
        return
    path = ledger_path(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write("\n".join(lines) + "\n")
        f.flush()
        os.fsync(f.fileno())
