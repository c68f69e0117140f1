"""Dry-scale sweeps: a paper spec run end to end with everything the paper fixes kept and only
sizes shrunk, so its whole path (benchmark setup, readers, teachers, caches, protocol, stage graph,
dispatch, tables) is exercised on a laptop or a test cluster before GPU time is spent.

    thaw sweep launch paper-main --dry-scale [--profile slurm]

Kept: benchmarks and their clients, views, camera mapping, state/action layout, chunk, flow
steps, aligned layer, lambda, teachers (of the same kind, with the paper's D_t), the protocol's
seeds x device slots, the stage graph and the cell structure, and what tells cells apart (the
quarter schedule against the full one; several tasks where the paper trains on several GPUs).
Shrunk: the backbone becomes the random-weight `tiny` architecture of the same family, the head
and image size are small, training steps in proportion to the paper's (dry_steps), two tasks for a
multi-GPU stage, one episode per task, teacher layers at the same relative depth of a tiny teacher.

The dry sweep is `<spec>-dry`, written as a spec of its own (`<root>/<spec>-dry.yaml`) whose
`dry_run:` block names the real sweep and maps each dry cell to the real cell id it stands for.
Every run is tagged `dry_run=1` and `paper_cell=<id>`; `thaw tables` never reads those runs
unless asked (`--dry-runs`), and then every table says so. Evaluation runs the benchmark's real
client where its environment exists on the node and a recorded stand-in where it does not.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from harness.config import preset_dict
from harness.errors import ThawError
from harness.io import atomic_write_text
from sweeps.cells import plan_cells
from sweeps.spec import SpecError, load_spec, resolve_spec_path

# the sizes a dry run shrinks (set over every cell; an axis over one of these keys keeps its values)
SHRINK: dict[str, Any] = {
    "model.backbone.weights": None, "model.backbone.arch": "tiny", "model.backbone.dtype": "float32",
    "model.backbone.gradient_checkpointing": False,
    "model.head.hidden": 64, "model.head.layers": 2, "model.head.heads": 4, "model.image_size": 64,
    "train.batch_size": 4, "train.per_device_batch": 2,  # 2 tasks x 2 (DRY_TASKS): no accumulation "train.warmup_steps": 1,
    "train.checkpoint_every": 2, "train.log_every": 1, "train.precision": "fp32",
    "eval.episodes_per_task": 1, "track.wandb": "disabled",
}
# a dry training takes one step per this many paper steps (at least MIN_DRY_STEPS): the paper's full
# 30,000-step schedule becomes 8 steps and Table V's quarter schedule 2, so the two stay distinct
# trainings, as they are in the paper (a fixed step count would make them one)
PAPER_STEPS_PER_DRY_STEP = 3750
MIN_DRY_STEPS = 2
# the most tasks (processes) a dry job of a multi-GPU stage runs: enough to exercise data-parallel
# training and a sharded cache build on a laptop or a test cluster
DRY_TASKS = 2
TEACHER_IMAGE_SIZE = 64
# depth of the paper's teachers (Qwen3-VL-8B's LM, Wan2.2-TI2V-5B's DiT) and of their tiny
# stand-ins (harness.teachers.tiny): a layer is read at the same relative depth
TEACHER_DEPTH = {"cosmos3-nano": (36, 4), "fast-wam": (30, 2)}


def dry_name(spec_name: str) -> str:
    return f"{spec_name}-dry"


def _dry_layer(teacher: str, layer: Any) -> Any:
    if teacher not in TEACHER_DEPTH or not isinstance(layer, int):
        return layer
    paper, tiny = TEACHER_DEPTH[teacher]
    return max(1, min(tiny, round(layer / paper * tiny)))


def dry_steps(paper_steps: int) -> int:
    return max(MIN_DRY_STEPS, -(-int(paper_steps) // PAPER_STEPS_PER_DRY_STEP))


def _scale_steps(data: dict[str, Any], base_steps: int) -> None:
    """Every train.steps of the spec (set, axes, includes) scaled by dry_steps; the base preset's
    schedule is set where the spec names none."""
    section = data.setdefault("set", {})
    section["train.steps"] = dry_steps(section.get("train.steps", base_steps))
    for name, axis in (data.get("axes") or {}).items():
        if name == "train.steps" and isinstance(axis, list):
            data["axes"][name] = [dry_steps(v) for v in axis]
        elif isinstance(axis, dict) and isinstance(axis.get("train.steps"), list):
            axis["train.steps"] = [dry_steps(v) for v in axis["train.steps"]]
    for rule in data.get("include") or []:
        if "train.steps" in rule:
            rule["train.steps"] = dry_steps(rule["train.steps"])


def _dry_resources(resources: dict[str, Any]) -> dict[str, Any]:
    """The spec's job shapes scaled down: a stage the paper runs as several tasks (one per GPU) keeps
    several (DRY_TASKS), so data-parallel training and sharded cache builds run in a dry run; GPUs,
    CPUs, memory and time are left to the profile, since shrunk jobs fit any node."""
    out = {}
    for stage, body in (resources or {}).items():
        if stage not in ("train", "cache"):
            continue
        tasks = int(body.get("tasks_per_node") or body.get("gpus") or 0)
        if tasks > 1:
            out[stage] = {"tasks_per_node": min(DRY_TASKS, tasks)}
    return out


def _absolute(value: Any) -> Any:
    return str(Path(value).resolve()) if isinstance(value, str) else value


def _datasets(data: dict[str, Any]) -> None:
    """Dataset paths made absolute: the stage jobs run elsewhere (in `set`, a zipped axis, or an axis
    over data.dataset itself)."""
    axes = data.get("axes") or {}
    sections = [data.get("set") or {}, axes, *[a for a in axes.values() if isinstance(a, dict)]]
    for section in sections:
        if "data.dataset" in section:
            v = section["data.dataset"]
            section["data.dataset"] = [_absolute(x) for x in v] if isinstance(v, list) else _absolute(v)


def dry_spec(spec_ref: str | Path, root: str | Path, write: bool = True) -> tuple[Path, dict[str, int]]:
    """Write the dry spec of `spec_ref` under `root` -> (its path, {teacher: D_t} to build);
    with write=False the spec is only made (dry_spec_data), for a pre-flight before anything is written."""
    out, data, dims = dry_spec_data(spec_ref, root)
    if write:
        atomic_write_text(out, yaml.safe_dump(data, sort_keys=False))
    return out, dims


def dry_spec_data(spec_ref: str | Path, root: str | Path) -> tuple[Path, dict[str, Any], dict[str, int]]:
    """(where the dry spec goes, its contents, {teacher: D_t} to build), nothing written."""
    path = resolve_spec_path(spec_ref)
    spec = load_spec(path)
    if spec.name.endswith("-dry") or spec.dry_run:
        raise SpecError(f"{path}: already a dry-run spec; give the real spec ({spec.name.removesuffix('-dry')})")
    real = plan_cells(spec)
    for cell in real:
        dataset = cell.get("data.dataset")
        if dataset is None or not Path(dataset).is_dir():
            raise ThawError(f"dry run of {spec.name}: cell {cell.name} reads its {cell.get('data.benchmark')} dataset "
                            f"from '{dataset}', which does not exist; a dry run reads the real dataset layout "
                            "(set data.dataset in the spec, or put the dataset there)")
    data = copy.deepcopy(yaml.safe_load(path.read_text()))
    _datasets(data)
    dims = {c.cache.teacher: int(c.get("align.teacher_dim")) for c in real if c.cache is not None}
    teachers_dir = Path(root).resolve() / "dry-teachers"
    data["teachers"] = {
        name: {**body, "weights": str(teachers_dir / f"{name}-d{dims.get(name, 0)}"),
               "layer": _dry_layer(name, body.get("layer")), "image_size": TEACHER_IMAGE_SIZE}
        for name, body in (data.get("teachers") or {}).items()}
    data["name"] = dry_name(spec.name)
    data["description"] = f"dry run of {spec.name} (paper shapes, shrunk sizes): {spec.description}"
    data["set"] = {**(data.get("set") or {}), **SHRINK}
    _scale_steps(data, int(real[0].get("train.steps")) if len({c.get("train.steps") for c in real}) == 1
                 else int(preset_dict(spec.base).get("train", {}).get("steps", 1)))
    shapes = _dry_resources(data.pop("resources", None))
    if shapes:
        data["resources"] = shapes
    data["dry_run"] = {"of": spec.name, "spec": str(path), "digest": spec.digest,
                       "cells": {c.name: c.id for c in real}}
    out = Path(root).resolve() / f"{data['name']}.yaml"
    return out, data, {t: dims[t] for t in sorted(dims) if t in data["teachers"]}


def build_teachers(spec_path: Path, dims: dict[str, int]) -> list[Path]:
    """The tiny teachers a dry spec names, each with its paper D_t (kept when already there)."""
    from harness.teachers.tiny import save_tiny_teacher

    spec = load_spec(spec_path)
    # V-JEPA2-AC reads the robot state: post-trained on the benchmark, its state encoder is that wide
    states = {c.cache.teacher: int(c.get("model.head.state_dim")) for c in plan_cells(spec) if c.cache is not None}
    made = []
    for name, dim in dims.items():
        folder = Path(spec.teachers[name]["weights"])
        if not (folder / ".complete").is_file():
            save_tiny_teacher(name, folder, image_size=TEACHER_IMAGE_SIZE, dim=dim, state_dim=states.get(name))
            (folder / ".complete").write_text("")
        made.append(folder)
    return made


def prepare(spec_ref: str | Path, root: str | Path, profile_ref: str | Path = "local",
            targets: dict[str, str] | None = None) -> Path:
    """The dry spec of `spec_ref`, with its tiny teachers built: what `launch` runs. The dry plan passes
    the pre-flight of every job shape (and, on SLURM, the cluster's `sbatch --test-only`) before the
    spec and the teachers' weights are written, so a refused launch leaves nothing behind."""
    from sweeps.launch import plan
    from sweeps.preflight import check_cluster
    from sweeps.spec import parse_spec

    out, data, dims = dry_spec_data(spec_ref, root)
    _, _, profile, graph = plan(parse_spec(copy.deepcopy(data), str(out)), profile_ref, root, targets)
    if profile.backend == "slurm":
        check_cluster(graph, profile.settings())
    atomic_write_text(out, yaml.safe_dump(data, sort_keys=False))
    build_teachers(out, dims)
    return out


class DryEval:
    """A dry run's evaluation: the benchmark's real client where its environment is on this node,
    else the deterministic stand-in (sweeps.standins), which records that it stood in and why."""

    def __init__(self, config: dict[str, Any], checkpoint_dir: str, eval_seed: int, device_slot: str, out_dir: str,
                 tags: dict[str, Any] | None = None):
        self.args = (config, checkpoint_dir, eval_seed, device_slot, out_dir)
        self.tags = dict(tags or {})

    def __call__(self):
        from harness.eval.external import default_client_python, is_external
        from harness.eval.job import EvalJob
        from sweeps.standins import StandInEval

        config = self.args[0]
        bench = config["data"]["benchmark"]
        if is_external(bench):
            python = Path(config["eval"].get("client_python") or default_client_python(bench))
            if not python.exists():
                reason = f"no {bench} environment at {python} on this node"
                return StandInEval(*self.args, tags={**self.tags, "standin_reason": reason})()
        return EvalJob(*self.args, tags=self.tags)()
