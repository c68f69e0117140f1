"""The sweep manifest: the planned graph and every submission, on disk, written atomically.

    {"schema": 1, "sweep": ..., "spec": path, "spec_digest": ..., "profile": {...},
     "cells": {id: {"name", "labels", "cache"}}, "nodes": {key: Node.as_dict()},
     "jobs": {key: {"backend", "job_id", "folder", "submitted", "attempt"}}, "history": [...]}

`status` reads it from any shell; `launch` reads it to submit only what is neither done nor
live. Writes go through a temp file + rename, so a killed launcher leaves the previous manifest.
"""

from __future__ import annotations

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
            "profile": {"name": profile.name, "path": profile.path, "backend": profile.backend,
                        "max_parallel": profile.max_parallel},
            "cells": {c.id: {"name": c.name, "labels": c.labels, "cache": c.cache.id if c.cache else None}
                      for c in cells},
            "nodes": {n.key: n.as_dict() for n in graph.order()}, "jobs": {}, "history": []}


def read_manifest(path: str | Path) -> dict[str, Any]:
    try:
        data = read_json(path)
    except ResultsError as exc:
        raise SpecError(f"no sweep here: {exc}") from None
    if data.get("schema") != SCHEMA:
        raise SpecError(f"{path}: manifest schema {data.get('schema')} is not {SCHEMA}")
    return data


def write_manifest(path: str | Path, manifest: dict[str, Any]) -> None:
    atomic_write_json(path, manifest)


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
