"""The job graph of a sweep: per cell, cache -> train -> eval x protocol -> aggregate.

A cache, a training or an evaluation shared by several cells is one node that lists them all (its id
is the hash of its own inputs, sweeps.cells.train_id / eval_id). Every node
is data (import path + JSON kwargs + resources + done marker), so the manifest holds the whole
graph and any backend can run it. Sibling nodes (same stage, same resources, same parents) form
a `group`, which the SLURM backend submits as one job array.

Layout under a results root: what a job produces is content-addressed (named by the cell or cache
id, hashes of what decides the result), so a cell or cache planned by several sweeps is one folder,
built once, whichever sweep got there first:
    <root>/caches/<cache id>/        teacher caches
    <root>/runs/<train id>/train/    training run folders (harness.train), one per training's inputs
    <root>/state/<stage>__<id>...    done markers of cache, train and eval jobs (<key>.done.json, and
                                     <key>.attempts.jsonl with one line per (re)start); an eval job is
                                     eval__<eval id>__s<seed>-<slot>
    <root>/results/                  the results store (eval records), read by the tables
and per sweep, `<root>/<sweep name>/`:
    manifest.json                    what was planned and submitted (sweeps.manifest)
    cells/<cell id>.json             per-cell aggregates; state/aggregate__<cell id>.done.json
    state/local_runner.json          the local runner's record of its jobs
    logs/                            submitit folders (stdout/stderr per job)
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sweeps import eval_sizing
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
    key: str  # "train/t1a2b...", "eval/e3c4d.../s0-a100", "aggregate/c5e6f..."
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


@functools.lru_cache(maxsize=1 << 16)  # a cell's evaluations on one slot share theirs
def _group(stage: str, resources_digest: str, deps: tuple[str, ...]) -> str:
    """Siblings: the nodes of one stage with the same resources and parents."""
    import hashlib

    text = "|".join([resources_digest, *sorted(deps)])
    return f"{stage}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def _listing(folder: Path) -> set[str]:
    """The names in `folder` (none if absent): one directory read instead of a stat per node."""
    try:
        return set(os.listdir(folder))
    except OSError:
        return set()


def _add(g: Graph, node: Node, sharing: dict[str, dict[str, None]]) -> None:
    """Add `node`, or note its cell for the node already there (a stage shared by several cells; the
    node's cells are set once at the end, so a cache shared by 10^4 cells is not copied 10^4 times)."""
    have = g.nodes.get(node.key)
    if have is None:
        g.nodes[node.key] = node
    else:
        sharing.setdefault(node.key, dict.fromkeys(have.cells)).update(dict.fromkeys(node.cells))


def _legacy_trainings(cells: list[Cell], p: dict[str, Path], runs: set[str] | None = None,
                      done_names: set[str] | None = None) -> dict[str, tuple[str, str]]:
    """{train id: (run folder, done marker)} for trainings a root holds under the cell-named layout
    (runs/<cell id>/train, state/train__<cell id>.done.json) that came before stage ids and that no
    launch has moved to their train id yet (migrate_legacy): planned from where they are, so they are
    resumed or reused instead of trained again. A finished one wins."""
    runs = _listing(p["runs"]) if runs is None else runs
    done_names = _listing(p["done"]) if done_names is None else done_names
    found: dict[str, tuple[bool, str, str]] = {}
    for cell in cells:
        if cell.id == cell.train or cell.train in runs or cell.id not in runs:
            continue
        run_dir = p["runs"] / cell.id / "train"
        if not run_dir.is_dir():
            continue
        done = p["done"] / f"train__{cell.id}.done.json"
        finished = done.name in done_names
        if cell.train not in found or (finished and not found[cell.train][0]):
            found[cell.train] = (finished, str(run_dir), str(done))
    return {t: (run_dir, done) for t, (_, run_dir, done) in found.items()}


def migrate_legacy(cells: list[Cell], root: str | Path) -> list[str]:
    """Give each cell-named training of the root its train id (runs/<train id> links to the cell's
    folder, its done marker is copied to the train id's name), so every later plan, of any sweep and
    protocol, finds it there. Run under the root's submission lock; -> the train ids moved."""
    p = sweep_paths(root, "-")
    moved = []
    for train, (run_dir, done) in _legacy_trainings(cells, p).items():
        # the done marker first: a training is known by its link, so a launch killed between the two steps
        # leaves a marker the next plan does not read yet (it plans from the cell's folder and moves it
        # again), never a link without its marker (which would plan a finished training as unfinished)
        if Path(done).is_file():
            import shutil

            tmp = p["done"] / f".train__{train}.done.json.tmp"
            shutil.copyfile(done, tmp)
            tmp.replace(p["done"] / f"train__{train}.done.json")
        (p["runs"] / train).symlink_to(Path(run_dir).parent.name, target_is_directory=True)
        moved.append(train)
    return moved


def _eval_refs(evals: list[Node], done) -> dict[str, Any]:
    """How an aggregate finds its evaluations' done markers: their keys (short: a 10^4-cell manifest
    holds 4 x 10^4 of them), or their paths where one is not where its key puts it."""
    if all(n.done_file == done(n.key) for n in evals):
        return {"evals": [n.key for n in evals], "state_dir": done("x").rpartition("/")[0]}
    return {"eval_done": [n.done_file for n in evals]}


def _membership(config: dict[str, Any]) -> dict[str, Any]:
    """The tags by which the results store files an evaluation under this cell (sweep, cell, study, ...)."""
    return dict(t.split("=", 1) for t in config["track"].get("tags", []) if "=" in t)


def build_graph(spec: SweepSpec, cells: list[Cell], profile: Profile, root: str | Path,
                targets: dict[str, str] | None = None) -> Graph:
    targets = {**DEFAULT_TARGETS, **(targets or {})}
    p = sweep_paths(root, spec.name)
    profile.check_slots({slot for c in cells for _, slot in c.protocol}, spec.path)
    g = Graph()

    runs, caches, results = str(p["runs"]), str(p["caches"]), str(p["results"])
    shared_done, own_done, cells_dir = str(p["done"]), str(p["state"]), str(p["cells"])

    def done(key: str) -> str:
        # an aggregate summarises the cell for this sweep; every other job's output is shared by the root
        folder = own_done if key.startswith("aggregate/") else shared_done
        return f"{folder}/{key.replace('/', '__')}.done.json"

    # one resources dict (and its digest) per stage and slot, shared by the nodes that have it
    shapes: dict[tuple[str, str | None], tuple[dict[str, Any], str]] = {}

    def resources(stage: str, slot: str | None = None) -> tuple[dict[str, Any], str]:
        if (stage, slot) not in shapes:
            from sweeps.cells import digest

            res = profile.resources(stage, slot, spec.resources)
            shapes[(stage, slot)] = (res, digest(res, 16))
        return shapes[(stage, slot)]

    # (eval section, data section, slot) -> (resources, their digest, the sizing the job's kwargs carry)
    sized: dict[tuple[int, int, str], tuple[dict[str, Any], str, dict[str, Any] | None]] = {}
    pinned = "time_min" in (spec.resources or {}).get("eval", {})

    def eval_resources(config: dict[str, Any], slot: str) -> tuple[dict[str, Any], str, dict[str, Any] | None]:
        key = (id(config["eval"]), id(config["data"]), slot)
        if key not in sized:
            from sweeps.cells import digest

            res, rd = resources("eval", slot)
            s = eval_sizing.size(config, slot, res, profile.eval_plan, spec_sized="eval" in (spec.resources or {}))
            if s is None:
                sized[key] = (res, rd, None)
            else:
                if not pinned:  # the spec's time limit stands; otherwise the plan's (or the budget's)
                    res = {**res, "time_min": s.time_min}
                    rd = digest(res, 16)
                sized[key] = (res, rd, {"eval": s.eval, "predicted_min": round(s.predicted_min, 1), "source": s.source})
        return sized[key]

    done_names = _listing(p["done"])
    legacy = _legacy_trainings(cells, p, _listing(p["runs"]), done_names)
    sharing: dict[str, dict[str, None]] = {}
    # (id of a cell's align section, cache folder) -> (that section, kept alive so its id stays its own; the
    # section the cell's training reads)
    aligns: dict[tuple[int, str], tuple[dict[str, Any], dict[str, Any]]] = {}
    for cell in cells:
        # the section the graph sets is made once per distinct (align section, cache); the others are the
        # cell's own (nothing mutates them), so nodes share them and the manifest stores each once
        # (sweeps.manifest knows sections by identity)
        config = dict(cell.config)
        train_deps: tuple[str, ...] = ()
        if cell.cache is not None:
            ck = cell.cache
            cache_dir = f"{caches}/{ck.id}"
            key = f"cache/{ck.id}"
            res, rd = resources("cache")
            _add(g, Node(key, "cache", (cell.id,), (), targets["cache"],
                         {"config": cell.config, "out": cache_dir, "teacher": ck.teacher, "weights": ck.weights,
                          "layer": ck.layer, "clip_frames": ck.clip_frames, "image_size": ck.image_size,
                          "dtype": ck.dtype}, done(key), res, _group("cache", rd, ())), sharing)
            # the trained run reads the cache; its width comes from the cache itself
            made = (id(cell.config["align"]), cache_dir)
            if made not in aligns:
                aligns[made] = (cell.config["align"], {**cell.config["align"], "cache": cache_dir, "teacher_dim": None})
            config["align"] = aligns[made][1]
            train_deps = (key,)
        # one training per train id, whichever cells (of this sweep or another of the root) need it
        tkey = f"train/{cell.train}"
        run_dir, tdone = legacy.get(cell.train) or (f"{runs}/{cell.train}/train", done(tkey))
        res, rd = resources("train")
        config["out_dir"] = run_dir.rpartition("/")[0]
        _add(g, Node(tkey, "train", (cell.id,), train_deps, targets["train"],
                     {"config": config, "run_dir": run_dir}, tdone, res, _group("train", rd, train_deps)), sharing)
        eval_keys = []
        for seed, slot in cell.protocol:
            ekey = f"eval/{cell.evaluation}/s{seed}-{slot}"
            res, rd, sizing = eval_resources(config, slot)
            legacy_done = f"eval__{cell.id}__s{seed}-{slot}.done.json"
            _add(g, Node(ekey, "eval", (cell.id,), (tkey,), "sweeps.stages:EvalStage",
                         {"impl": targets["eval"], "config": config, "train_run_dir": run_dir, "eval_seed": int(seed),
                          "device_slot": slot, "out_dir": results, **({"sizing": sizing} if sizing else {})},
                         f"{shared_done}/{legacy_done}" if legacy_done in done_names else done(ekey), res,
                         _group("eval", rd, (tkey,)), slot), sharing)
            eval_keys.append(ekey)
        akey = f"aggregate/{cell.id}"
        res, _ = resources("aggregate")
        g.add(Node(akey, "aggregate", (cell.id,), tuple(eval_keys), targets["aggregate"],
                   {"results_root": results, "cell": cell.id, "expected_runs": len(eval_keys),
                    "out": f"{cells_dir}/{cell.id}.json",
                    # the evaluations may be shared with other cells and sweeps: found by their done markers
                    # (named by their keys, in the root's state folder, unless a layout before stage ids
                    # named one otherwise), and the records say that this cell (its sweep, its study)
                    # counts them too
                    **_eval_refs([g.nodes[k] for k in eval_keys], done),
                    "membership": _membership(config)}, done(akey), res, akey))
    for key, shared in sharing.items():
        if len(shared) > len(g.nodes[key].cells):
            g.nodes[key] = Node(**{**g.nodes[key].__dict__, "cells": tuple(shared)})
    checked: set[tuple[str, str]] = set()
    for n in g.nodes.values():  # the manifest must hold every job as data: one node of each stage and target
        if (n.stage, n.target) not in checked:
            json.dumps(n.kwargs)
            checked.add((n.stage, n.target))
    return g
