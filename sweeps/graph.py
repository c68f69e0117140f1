"""The job graph of a sweep: per cell, cache -> train -> eval x protocol -> aggregate.

A cache shared by several cells is one node that all of their trainings depend on. Every node
is data (import path + JSON kwargs + resources + done marker), so the manifest holds the whole
graph and any backend can run it. Sibling nodes (same stage, same resources, same parents) form
a `group`, which the SLURM backend submits as one job array.

Layout under a results root: what a job produces is content-addressed (named by the cell or cache
id, hashes of what decides the result), so a cell or cache planned by several sweeps is one folder,
built once, whichever sweep got there first:
    <root>/caches/<cache id>/        teacher caches
    <root>/runs/<cell id>/train/     training run folders (harness.train)
    <root>/state/<stage>__<id>...    done markers of cache, train and eval jobs (<key>.done.json, and
                                     <key>.attempts.jsonl with one line per (re)start)
    <root>/results/                  the results store (eval records), read by the tables
and per sweep, `<root>/<sweep name>/`:
    manifest.json                    what was planned and submitted (sweeps.manifest)
    cells/<cell id>.json             per-cell aggregates; state/aggregate__<cell id>.done.json
    state/local_runner.json          the local runner's record of its jobs
    logs/                            submitit folders (stdout/stderr per job)
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sweeps.cells import Cell
from sweeps.profiles import Profile
from sweeps.spec import SweepSpec
from sweeps.stages import EVAL_TARGET

DEFAULT_TARGETS = {
    "cache": "sweeps.stages:CacheStage",
    "train": "sweeps.stages:TrainStage",
    "eval": EVAL_TARGET,  # the evaluation implementation EvalStage calls
    "aggregate": "sweeps.stages:AggregateStage",
}
STANDIN_TARGETS = {"cache": "sweeps.standins:StandInCache", "train": "sweeps.standins:StandInTrain",
                   "eval": "sweeps.standins:StandInEval", "aggregate": "sweeps.stages:AggregateStage"}


@dataclass(frozen=True)
class Node:
    key: str  # "train/c1a2b...", "eval/c1a2b.../s0-a100"
    stage: str
    cells: tuple[str, ...]
    deps: tuple[str, ...]
    target: str
    kwargs: dict[str, Any]
    done_file: str
    resources: dict[str, Any]
    group: str = ""
    slot: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "stage": self.stage, "cells": list(self.cells), "deps": list(self.deps),
                "target": self.target, "kwargs": self.kwargs, "done_file": self.done_file,
                "resources": self.resources, "group": self.group, "slot": self.slot}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Node:
        return cls(d["key"], d["stage"], tuple(d["cells"]), tuple(d["deps"]), d["target"], d["kwargs"],
                   d["done_file"], d["resources"], d.get("group", ""), d.get("slot"))


@dataclass
class Graph:
    nodes: dict[str, Node] = field(default_factory=dict)

    def add(self, node: Node) -> None:
        self.nodes.setdefault(node.key, node)

    def order(self) -> list[Node]:
        """Topological order (stages in pipeline order; keys sorted within a stage)."""
        rank = {"cache": 0, "train": 1, "eval": 2, "aggregate": 3}
        return sorted(self.nodes.values(), key=lambda n: (rank[n.stage], n.key))


def sweep_paths(root: str | Path, sweep: str) -> dict[str, Path]:
    base = Path(root).resolve()
    return {"sweep": base / sweep, "manifest": base / sweep / "manifest.json", "cells": base / sweep / "cells",
            "state": base / sweep / "state", "logs": base / sweep / "logs", "caches": base / "caches",
            "runs": base / "runs", "done": shared_state_dir(root), "results": base / "results"}


def shared_state_dir(root: str | Path) -> Path:
    """The root's own state, shared by all its sweeps: done markers, the submission lock, the ledger."""
    return Path(root).resolve() / "state"


def job_log_folder(root: str | Path, sweep: str) -> Path:
    """submitit's folder pattern for the sweep's jobs: one folder per job id under logs/."""
    return sweep_paths(root, sweep)["logs"] / "%j"


def tidy_log_folder(pattern: Path) -> None:
    """submitit stages each submission in a folder named by the literal pattern ('logs/%j') and
    leaves it behind empty; removed so logs/ holds only real job folders."""
    try:
        pattern.rmdir()
    except OSError:  # absent, or not empty (a submission in flight)
        pass


def _group(stage: str, resources: dict, deps: tuple[str, ...]) -> str:
    from sweeps.cells import digest

    return f"{stage}-{digest({'r': resources, 'd': sorted(deps)}, 8)}"


def build_graph(spec: SweepSpec, cells: list[Cell], profile: Profile, root: str | Path,
                targets: dict[str, str] | None = None) -> Graph:
    targets = {**DEFAULT_TARGETS, **(targets or {})}
    p = sweep_paths(root, spec.name)
    profile.check_slots({slot for c in cells for _, slot in c.protocol}, spec.path)
    g = Graph()

    def done(key: str) -> str:
        # an aggregate summarises the cell for this sweep; every other job's output is shared by the root
        folder = p["state"] if key.startswith("aggregate/") else p["done"]
        return str(folder / (key.replace("/", "__") + ".done.json"))

    for cell in cells:
        config = copy.deepcopy(cell.config)
        train_deps: tuple[str, ...] = ()
        if cell.cache is not None:
            ck = cell.cache
            cache_dir = str(p["caches"] / ck.id)
            key = f"cache/{ck.id}"
            res = profile.resources("cache", None, spec.resources)
            g.add(Node(key, "cache", (cell.id,), (), targets["cache"],
                       {"config": cell.config, "out": cache_dir, "teacher": ck.teacher, "weights": ck.weights,
                        "layer": ck.layer, "clip_frames": ck.clip_frames, "image_size": ck.image_size,
                        "dtype": ck.dtype}, done(key), res, _group("cache", res, ())))
            if cell.id not in g.nodes[key].cells:  # a cache shared by later cells lists them all
                shared = g.nodes[key]
                g.nodes[key] = Node(**{**shared.__dict__, "cells": (*shared.cells, cell.id)})
            # the trained run reads the cache; its width comes from the cache itself
            config["align"]["cache"] = cache_dir
            config["align"]["teacher_dim"] = None
            train_deps = (key,)
        run_dir = str(p["runs"] / cell.id / "train")
        tkey = f"train/{cell.id}"
        res = profile.resources("train", None, spec.resources)
        config["out_dir"] = str(p["runs"] / cell.id)
        g.add(Node(tkey, "train", (cell.id,), train_deps, targets["train"], {"config": config, "run_dir": run_dir},
                   done(tkey), res, _group("train", res, train_deps)))
        eval_keys = []
        for seed, slot in cell.protocol:
            ekey = f"eval/{cell.id}/s{seed}-{slot}"
            res = profile.resources("eval", slot, spec.resources)
            g.add(Node(ekey, "eval", (cell.id,), (tkey,), "sweeps.stages:EvalStage",
                       {"impl": targets["eval"], "config": config, "train_run_dir": run_dir, "eval_seed": int(seed),
                        "device_slot": slot, "out_dir": str(p["results"])},
                       done(ekey), res, _group("eval", res, (tkey,)), slot))
            eval_keys.append(ekey)
        akey = f"aggregate/{cell.id}"
        res = profile.resources("aggregate", None, spec.resources)
        g.add(Node(akey, "aggregate", (cell.id,), tuple(eval_keys), targets["aggregate"],
                   {"results_root": str(p["results"]), "cell": cell.id, "expected_runs": len(eval_keys),
                    "out": str(p["cells"] / f"{cell.id}.json")}, done(akey), res, akey))
    for n in g.nodes.values():
        json.dumps(n.kwargs)  # the manifest must hold every job as data
    return g
