"""The sweep manifest: the planned graph and every submission, on disk, written atomically.

    {"schema": 2, "sweep": ..., "spec": path, "spec_digest": ..., "profile": {...},
     "cells": {id: {"name", "labels", "cache"}}, "nodes": {key: Node.as_dict()},
     "configs": {ref: {...}}, "sections": {id: {...}}, "jobs": {key: {"backend", "job_id", "folder", "submitted", "attempt"}},
     "history": [...], "intents": {token: {"keys", "name", "folder", "jobs"}}}

On disk a node's config is a reference into `configs`, which holds each distinct config once (a
cell's train and eval nodes share one) as a map of its sections (model, data, align, train, eval,
track) to ids in `sections`, each distinct section stored once: the cells of a grid differ in a few
sections, and a 10^4-cell manifest would otherwise repeat the same model section 5 x 10^4 times. Reading puts the
configs back together (the nodes of one cell share its section objects), so everything that reads a
manifest sees full configs; schema 1 manifests (configs inline) are read as they are.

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

SCHEMA = 2
READABLE = (1, 2)
CONFIG = "$config"  # a node's config on disk: {"$config": ref} into the manifest's `configs`
SECTIONS = "$sections"  # a config there: {"$sections": {name: section id}, other top-level keys inline}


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
    if data.get("schema") not in READABLE:
        raise SpecError(f"{path}: manifest schema {data.get('schema')} is not one of {', '.join(map(str, READABLE))}")
    _join_configs(data, _root_of(path))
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


ROOT_MARK = "@/"  # a path under the results root, as the manifest stores it (the root is two folders up)


def _root_of(path: str | Path) -> str:
    return str(Path(path).resolve().parent.parent)


def _relative(value: Any, root: str) -> Any:
    """Paths under `root` (a node's done marker, its folders) as ROOT_MARK + the rest: every node names
    several, and a 10^4-cell manifest would repeat the root's path 3 x 10^5 times."""
    if isinstance(value, str) and value.startswith(root + "/"):
        return ROOT_MARK + value[len(root) + 1:]
    if isinstance(value, list):
        return [_relative(v, root) for v in value]
    return value


def _absolute(value: Any, root: str) -> Any:
    if isinstance(value, str) and value.startswith(ROOT_MARK):
        return f"{root}/{value[len(ROOT_MARK):]}"
    if isinstance(value, list):
        return [_absolute(v, root) for v in value]
    return value


def _split_configs(manifest: dict[str, Any], root: str) -> dict[str, Any]:
    """The manifest as written: each distinct node config once in `configs` (a cell's train and eval
    nodes share theirs), as section ids, each distinct section once in `sections`; paths under the
    root relative to it."""
    import hashlib

    sections: dict[str, Any] = {}
    section_ids: dict[int, str] = {}
    configs: dict[str, Any] = {}
    config_ids: dict[int, str] = {}
    out_nodes = {}
    for key, node in manifest["nodes"].items():
        kwargs = {k: _relative(v, root) for k, v in node.get("kwargs", {}).items() if k != "config"}
        node = {**node, "done_file": _relative(node["done_file"], root), "kwargs": kwargs}
        config = manifest["nodes"][key].get("kwargs", {}).get("config")
        if not isinstance(config, dict) or CONFIG in config:
            if config is not None:
                kwargs["config"] = config
            out_nodes[key] = node
            continue
        ref = config_ids.get(id(config))
        if ref is None:
            split: dict[str, Any] = {}
            refs: dict[str, str] = {}
            for name, value in config.items():
                if not isinstance(value, dict):
                    split[name] = _relative(value, root)
                    continue
                sid = section_ids.get(id(value))
                if sid is None:
                    text = json.dumps(value, sort_keys=True, allow_nan=False)
                    sid = hashlib.blake2b(text.encode(), digest_size=8).hexdigest()
                    sections.setdefault(sid, value)
                    section_ids[id(value)] = sid
                refs[name] = sid
            split[SECTIONS] = refs
            ref = config_ids[id(config)] = str(len(configs))
            configs[ref] = split
        kwargs["config"] = {CONFIG: ref}
        out_nodes[key] = node
    jobs = {k: {**j, "folder": _relative(j["folder"], root)} if "folder" in j else j
            for k, j in manifest.get("jobs", {}).items()}
    return {**manifest, "schema": SCHEMA, "nodes": out_nodes, "jobs": jobs, "configs": configs, "sections": sections}


def _join_configs(data: dict[str, Any], root: str) -> None:
    """In place: node configs as full nested dicts again and paths absolute (the inverse of
    _split_configs; nodes that shared a config on disk share one dict in memory)."""
    sections = data.pop("sections", None) or {}
    configs = data.pop("configs", None) or {}
    for job in data.get("jobs", {}).values():
        if "folder" in job:
            job["folder"] = _absolute(job["folder"], root)
    joined: dict[str, dict[str, Any]] = {}
    for node in data["nodes"].values():
        node["done_file"] = _absolute(node["done_file"], root)
        kwargs = node.get("kwargs", {})
        for k, v in kwargs.items():
            if k != "config":
                kwargs[k] = _absolute(v, root)
        config = kwargs.get("config")
        if not (isinstance(config, dict) and CONFIG in config):
            continue
        ref = config[CONFIG]
        if ref not in joined:
            try:
                split = dict(configs[ref])
                refs = split.pop(SECTIONS)
                joined[ref] = {**{k: _absolute(v, root) for k, v in split.items()},
                               **{name: sections[sid] for name, sid in refs.items()}}
            except KeyError as exc:
                raise SpecError(f"manifest node {node['key']}: its config names {exc}, which the manifest does "
                                "not hold (a damaged manifest; launch the sweep again to rewrite it)") from None
        kwargs["config"] = joined[ref]
    data["schema"] = SCHEMA


def write_manifest(path: str | Path, manifest: dict[str, Any]) -> None:
    """The whole manifest, atomically and compact (a 10^4-cell plan is read and written by every launch
    and status); it holds every journal entry, so the journal starts afresh."""
    atomic_write_json(path, _split_configs(manifest, _root_of(path)), indent=None)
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
