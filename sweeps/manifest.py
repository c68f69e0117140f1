"""The sweep manifest: the planned graph and every submission, on disk, written atomically.

    {"schema": 1, "sweep": ..., "spec": path, "spec_digest": ..., "profile": {...},
     "cells": {id: {"name", "labels", "cache"}}, "nodes": {key: Node.as_dict()},
     "jobs": {key: {"backend", "job_id", "folder", "submitted", "attempt"}}, "history": [...],
     "intents": {token: {"keys", "name", "folder", "jobs"}}}

`status` reads it from any shell; `launch` reads it to submit only what is neither done nor
live. Writes go through a temp file + rename, so a killed launcher leaves the previous manifest.

Each sbatch call is a small transaction in the append-only journal: an intent (its token, job name
and keys, in array order) before the call, the job ids after it, and a release once the held jobs
may start. An intent still open when the manifest is read is a launcher killed mid-call; what it
left is found by its job name and adopted (sweeps.adopt).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from harness.io import atomic_write_json
from harness.results import ResultsError, read_json
from sweeps.graph import Graph, Node
from sweeps.spec import SpecError

SCHEMA = 1


def new_manifest(spec, cells, profile, graph: Graph) -> dict[str, Any]:
    return {"schema": SCHEMA, "sweep": spec.name, "spec": spec.path, "spec_digest": spec.digest,
            "table": spec.table, "study": spec.study, "created": time.time(),
            "profile": profile.settings(),
            "cells": {c.id: {"name": c.name, "labels": c.labels, "cache": c.cache.id if c.cache else None}
                      for c in cells},
            "nodes": {n.key: n.as_dict() for n in graph.order()}, "jobs": {}, "history": []}


def journal_path(path: str | Path) -> Path:
    """Submissions since the manifest was last written, one JSON line per sbatch call (append-only):
    recording a job costs one short line, not a rewrite of a manifest of 10^4 cells."""
    return Path(path).with_suffix(".jobs.jsonl")


def read_manifest(path: str | Path) -> dict[str, Any]:
    try:
        data = read_json(path)
    except ResultsError as exc:
        raise SpecError(f"no sweep here: {exc}") from None
    if data.get("schema") != SCHEMA:
        raise SpecError(f"{path}: manifest schema {data.get('schema')} is not {SCHEMA}")
    journal = journal_path(path)
    if journal.is_file():
        for line in journal.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:  # a line torn by a kill mid-append: its sbatch is the last one
                continue
            apply_entry(data, entry)
    return data


def apply_entry(data: dict[str, Any], entry: dict[str, Any]) -> None:
    """One journal line into the manifest: an intent opens, job ids are recorded, a release closes it."""
    intents = data.setdefault("intents", {})
    if "intent" in entry and "keys" in entry:
        intents[entry["intent"]] = {"keys": entry["keys"], "name": entry["name"], "folder": entry["folder"],
                                    "jobs": None}
    for key, job in entry.get("jobs", {}).items():
        old = data["jobs"].get(key)
        if old and old.get("job_id") != job.get("job_id"):
            data["history"].append({"key": key, **old})
        data["jobs"][key] = job
    if "jobs" in entry and entry.get("intent") in intents:
        intents[entry["intent"]]["jobs"] = sorted({str(j["job_id"]).partition("_")[0] for j in entry["jobs"].values()})
    if "released" in entry:
        intents.pop(entry["released"], None)


def _append(path: str | Path, entry: dict[str, Any]) -> None:
    with open(journal_path(path), "a") as f:
        f.write(json.dumps(entry) + "\n")
        f.flush()
        os.fsync(f.fileno())


def record_intent(path: str | Path, manifest: dict[str, Any], token: str, name: str, folder: str,
                  keys: list[str]) -> None:
    """Before an sbatch call: what it is about to submit, on disk before sbatch runs."""
    entry = {"intent": token, "name": name, "folder": folder, "keys": keys}
    _append(path, entry)
    apply_entry(manifest, entry)


def record_jobs(path: str | Path, jobs: dict[str, dict[str, Any]], token: str | None = None,
                manifest: dict[str, Any] | None = None) -> None:
    """Append one sbatch call's job records to the journal, on disk before this returns."""
    entry: dict[str, Any] = {"jobs": jobs, **({"intent": token} if token else {})}
    _append(path, entry)
    if manifest is not None:  # idempotent where the caller has put the jobs in already
        apply_entry(manifest, entry)


def record_released(path: str | Path, manifest: dict[str, Any], token: str) -> None:
    """The call's held jobs were released: its transaction is closed."""
    _append(path, {"released": token})
    apply_entry(manifest, {"released": token})


def write_manifest(path: str | Path, manifest: dict[str, Any]) -> None:
    """The whole manifest, atomically; it holds every journal entry, so the journal starts afresh."""
    atomic_write_json(path, manifest)
    journal_path(path).unlink(missing_ok=True)


def merge_plan(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """A re-launch keeps the submissions of nodes that still exist; new nodes are added."""
    merged = dict(new)
    merged["created"] = old.get("created", new["created"])
    merged["jobs"] = {k: v for k, v in old.get("jobs", {}).items() if k in new["nodes"]}
    merged["history"] = old.get("history", [])
    return merged


RANK = {"cache": 0, "train": 1, "eval": 2, "aggregate": 3}


def nodes(manifest: dict[str, Any]) -> list[Node]:
    """The nodes in topological order (JSON with sorted keys does not keep the graph's order)."""
    return sorted((Node.from_dict(d) for d in manifest["nodes"].values()), key=lambda n: (RANK[n.stage], n.key))
