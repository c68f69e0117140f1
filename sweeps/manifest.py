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
import re
import time
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.io import atomic_write_text, read_text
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
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"no sweep here: {path}: file not found")
    try:
        text = read_text(path, "results file")
        data = json.loads(_unmarked(text, _root_of(path)))
    except ThawError as exc:
        raise SpecError(f"no sweep here: {exc}") from None
    except json.JSONDecodeError as exc:
        raise SpecError(f"no sweep here: results file '{path}' is not valid JSON ({exc.msg} at line {exc.lineno}); "
                        "it is damaged: restore or regenerate it") from None
    if not isinstance(data, dict):
        raise SpecError(f"no sweep here: {path}: expected a JSON object, got {type(data).__name__}")
    if data.get("schema") not in READABLE:
        raise SpecError(f"{path}: manifest schema {data.get('schema')} is not one of {', '.join(map(str, READABLE))}")
    _join_configs(data)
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
# Paths are marked on the JSON text, whichever field holds them (a node's done marker and folders, a
# config's cache): a 10^4-cell manifest names the root 3 x 10^5 times. In JSON text a quote that opens a
# string is never preceded by a backslash (a quote after one is escaped, inside a string) and a closing
# quote is never followed by '/', so an unescaped '"<root>/' is exactly a string that starts with the root.
_MARKED = re.compile(r'(?<!\\)"' + re.escape(ROOT_MARK))


def _root_of(path: str | Path) -> str:
    return str(Path(path).resolve().parent.parent)


def _opening(root: str) -> str:
    """A JSON string that starts with `root` + '/' opens so (the root as json.dumps writes it)."""
    return json.dumps(root + "/")[:-1]


def _marked(text: str, root: str) -> str:
    """The manifest's JSON text with every string under `root` as ROOT_MARK + the rest."""
    if '"' + ROOT_MARK in text and _MARKED.search(text):
        raise SpecError(f"a value of the sweep starts with '{ROOT_MARK}', which the manifest reserves for paths "
                        "under its results root: rename it")
    opening = _opening(root)
    if "\\" + opening in text:  # a quote inside a string before the root: only openings are marked
        return re.sub(r'(?<!\\)' + re.escape(opening), lambda _: '"' + ROOT_MARK, text)
    return text.replace(opening, '"' + ROOT_MARK)


def _unmarked(text: str, root: str) -> str:
    """The inverse of _marked, for the root the manifest is read under (the root may have moved)."""
    opening = _opening(root)
    if "\\" + '"' + ROOT_MARK in text:
        return _MARKED.sub(lambda _: opening, text)
    return text.replace('"' + ROOT_MARK, opening)


def _split_configs(manifest: dict[str, Any]) -> tuple[dict[str, Any], list[tuple[dict[str, Any], Any]]]:
    """(the manifest as written, what to put back): each distinct node config once in `configs` (a
    cell's train and eval nodes share theirs), as section ids, each distinct section once in
    `sections`. Each node's config is swapped for its reference in place, and swapped back by the
    caller once the text is made: copying 6 x 10^4 nodes and their kwargs to write them would cost
    more than encoding them. Configs and sections are known by identity: the planner shares one object
    per distinct section (sweeps.cells._Sections, sweeps.graph) and reading a manifest shares them
    again, so equal content is one object and nothing needs hashing here."""
    sections: dict[str, Any] = {}
    section_ids: dict[int, str] = {}
    configs: dict[str, Any] = {}
    config_ids: dict[int, dict[str, str]] = {}
    swapped: list[tuple[dict[str, Any], Any]] = []
    for node in manifest["nodes"].values():
        kwargs = node.get("kwargs", {})
        config = kwargs.get("config")
        if type(config) is not dict or CONFIG in config:
            continue
        ref = config_ids.get(id(config))
        if ref is None:
            split: dict[str, Any] = {}
            refs: dict[str, str] = {}
            for name, value in config.items():
                if type(value) is not dict:
                    split[name] = value
                    continue
                sid = section_ids.get(id(value))
                if sid is None:
                    sid = section_ids[id(value)] = f"s{len(sections)}"
                    sections[sid] = value
                refs[name] = sid
            split[SECTIONS] = refs
            ref = config_ids[id(config)] = {CONFIG: str(len(configs))}
            configs[ref[CONFIG]] = split
        swapped.append((kwargs, config))
        kwargs["config"] = ref
    return {**manifest, "schema": SCHEMA, "configs": configs, "sections": sections}, swapped


def _join_configs(data: dict[str, Any]) -> None:
    """In place: node configs as full nested dicts again (the inverse of _split_configs; nodes that
    shared a config on disk share one dict in memory, and configs their sections)."""
    sections = data.pop("sections", None) or {}
    configs = data.pop("configs", None) or {}
    joined: dict[str, dict[str, Any]] = {}
    for node in data["nodes"].values():
        kwargs = node.get("kwargs", {})
        config = kwargs.get("config")
        if not (isinstance(config, dict) and CONFIG in config):
            continue
        ref = config[CONFIG]
        if ref not in joined:
            try:
                split = dict(configs[ref])
                refs = split.pop(SECTIONS)
                joined[ref] = {**split, **{name: sections[sid] for name, sid in refs.items()}}
            except (KeyError, TypeError, AttributeError) as exc:
                raise SpecError(f"manifest node {node.get('key')}: its config names {exc}, which the manifest does "
                                "not hold (a damaged manifest; launch the sweep again to rewrite it)") from None
        kwargs["config"] = joined[ref]
    data["schema"] = SCHEMA


def write_manifest(path: str | Path, manifest: dict[str, Any]) -> None:
    """The whole manifest, atomically and compact (a 10^4-cell plan is read and written by every launch
    and status); it holds every journal entry, so the journal starts afresh."""
    disk, swapped = _split_configs(manifest)
    try:
        text = json.dumps(disk, sort_keys=True, allow_nan=False, separators=(",", ":"))
    finally:
        for kwargs, config in swapped:
            kwargs["config"] = config
    atomic_write_text(path, _marked(text, _root_of(path)) + "\n")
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
