"""launch / retry / cancel: plan, check, write the manifest, hand the graph to a backend, return.

Everything that can be wrong with the input (spec keys and values, empty axes, device slots
missing from the profile, an evaluation job that cannot be imported) is found while planning,
before the manifest is written or anything is submitted.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.locks import serialized
from sweeps import local, slurm
from sweeps.cells import plan_cells
from sweeps.graph import build_graph, migrate_legacy, shared_state_dir, sweep_paths
from sweeps.ledger import borrow_shared_jobs, lend_shared_jobs
from sweeps.manifest import merge_plan, new_manifest, read_manifest, write_manifest
from sweeps.preflight import check_cluster, check_shapes
from sweeps.profiles import load_profile
from sweeps.spec import SpecError, SweepSpec, load_spec
from sweeps.stages import import_target
from sweeps.state import node_states


def plan(spec_ref, profile_ref="local", root="runs/sweeps", targets=None):
    spec = load_spec(spec_ref) if not isinstance(spec_ref, SweepSpec) else spec_ref
    cells = plan_cells(spec)
    profile = load_profile(profile_ref)
    graph = build_graph(spec, cells, profile, root, targets)
    check_shapes(graph, {c.id: c.name for c in cells}, spec.resources)
    return spec, cells, profile, graph


def check_targets(graph) -> None:
    for target in sorted({n.target for n in graph.nodes.values()} | {n.kwargs["impl"] for n in graph.nodes.values()
                                                                    if n.stage == "eval"}):
        try:
            import_target(target)
        except ThawError:
            raise SpecError(f"stage target '{target}' cannot be imported") from None


SUBMIT_WAIT_S = 3600.0  # a concurrent launch of 10^4 cells takes minutes; wait for it rather than race it


@contextmanager
def submitting(root: str | Path):
    """The results root's submission lock: one launcher at a time decides what to submit and records
    it, so two sweeps launched at once that share a cell submit it once (the second sees the first's
    job in the ledger and waits for it)."""
    with serialized(submissions_lock(root), timeout=SUBMIT_WAIT_S):
        yield


def submissions_lock(root: str | Path) -> Path:
    return shared_state_dir(root) / "submissions"


def launch(spec_ref, profile_ref="local", root="runs/sweeps", targets=None) -> dict[str, Any]:
    spec, cells, profile, graph = plan(spec_ref, profile_ref, root, targets)
    check_targets(graph)
    if profile.backend == "slurm":
        check_cluster(graph, profile.settings())
    with submitting(root):
        if migrate_legacy(cells, root):  # trainings of a root laid out by cell: now found by their train ids
            graph = build_graph(spec, cells, profile, root, targets)
        return _launch(spec, cells, profile, graph, root)


def _launch(spec, cells, profile, graph, root) -> dict[str, Any]:
    from sweeps.adopt import adopt

    paths = sweep_paths(root, spec.name)
    manifest = new_manifest(spec, cells, profile, graph)
    if paths["manifest"].is_file():
        old = read_manifest(paths["manifest"])
        if old["profile"]["backend"] != profile.backend:
            raise SpecError(f"sweep '{spec.name}' under {paths['sweep']} was launched with the "
                            f"{old['profile']['backend']} backend; cancel it or use another --root")
        manifest = merge_plan(old, manifest)
        manifest["retried"] = old.get("retried", {})
        manifest["intents"] = old.get("intents", {})
        if old.get("cancelled"):  # a launch after a cancel submits the cancelled work again
            manifest["history"] += [{"key": k, **v} for k, v in manifest["jobs"].items()
                                    if not Path(manifest["nodes"][k]["done_file"]).is_file()]
            manifest["jobs"] = {k: v for k, v in manifest["jobs"].items()
                                if Path(manifest["nodes"][k]["done_file"]).is_file()}
    paths["sweep"].mkdir(parents=True, exist_ok=True)
    write_manifest(paths["manifest"], manifest)
    if profile.backend == "slurm":
        adopt(manifest, paths["manifest"])  # what a launcher killed mid-sbatch left, before anything is decided
        own = dict(manifest["jobs"])
        states = borrow_shared_jobs(manifest, root)
        if manifest["jobs"] != own:  # `status` from any shell shows the borrowed jobs
            write_manifest(paths["manifest"], manifest)
    else:
        states = node_states(manifest, root)
    counts: dict[str, int] = {}
    for s in states.values():
        counts[s["state"]] = counts.get(s["state"], 0) + 1
    if profile.backend == "slurm":
        submitted = slurm.submit(manifest, root, paths["manifest"], states)
        lend_shared_jobs(manifest, root, submitted)
        runner = None
    else:
        submitted = [k for k, s in states.items() if s["state"] == "not-submitted"]
        runner = local.start_runner(root, spec.name) if submitted or counts.get("pending") else None
    return {"sweep": spec.name, "dir": str(paths["sweep"]), "cells": len(cells), "nodes": len(graph.nodes),
            "submitted": submitted, "before": counts, "runner_pid": runner, "backend": profile.backend}


def find_manifest(sweep_ref: str, root: str | Path) -> tuple[Path, dict[str, Any]]:
    """A sweep by name (under root) or by spec name/path (its name)."""
    path = sweep_paths(root, sweep_ref)["manifest"]
    if not path.is_file():
        try:
            path = sweep_paths(root, load_spec(sweep_ref).name)["manifest"]
        except SpecError:
            pass
    if not path.is_file():
        raise SpecError(f"no launched sweep '{sweep_ref}' under {Path(root).resolve()} (launch it first)")
    return path, read_manifest(path)


def current_states(sweep_ref: str, root="runs/sweeps") -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The manifest and its node states, for `status`: a launcher's unfinished submission is adopted
    first, unless a launch holds the root's submission lock right now (then it is that launch's)."""
    from sweeps.adopt import adopt

    path, manifest = find_manifest(sweep_ref, root)
    if manifest["profile"]["backend"] == "slurm" and manifest.get("intents"):
        try:
            with serialized(submissions_lock(root), timeout=0):
                path, manifest = find_manifest(sweep_ref, root)
                adopt(manifest, path)
        except ThawError:
            pass
    return manifest, node_states(manifest, root)


def retry(sweep_ref: str, root="runs/sweeps") -> dict[str, Any]:
    """Clear failed (and blocked) stages, then launch again: only they and their children run."""
    path, manifest = find_manifest(sweep_ref, root)
    states = node_states(manifest, root)
    again = [k for k, s in states.items() if s["state"] in ("failed", "blocked")]
    now = time.time()
    for k in again:
        old = manifest["jobs"].pop(k, None)
        if old:
            manifest["history"].append({"key": k, **old, "retried": now})
        manifest.setdefault("retried", {})[k] = now
    write_manifest(path, manifest)
    result = launch(manifest["spec"], manifest["profile"]["path"], root, _targets(manifest))
    result["retried"] = again
    return result


def _targets(manifest) -> dict[str, str]:
    """The stage targets the sweep was launched with (a retry must not switch implementations)."""
    out = {}
    for n in manifest["nodes"].values():
        out[n["stage"]] = n["kwargs"]["impl"] if n["stage"] == "eval" else n["target"]
    return out


def cancel(sweep_ref: str, root="runs/sweeps") -> dict[str, Any]:
    path, manifest = find_manifest(sweep_ref, root)
    states = node_states(manifest, root)
    manifest["cancelled"] = time.time()
    write_manifest(path, manifest)  # the local runner stops at the flag
    if manifest["profile"]["backend"] == "slurm":
        ids = slurm.cancel(manifest, states)
    else:
        ids = local.cancel(manifest, root)
    return {"sweep": manifest["sweep"], "cancelled": ids}
