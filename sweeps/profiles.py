"""Cluster profiles: where each stage runs, and which resources each protocol device slot maps to.

A profile is YAML (sweeps/profiles/*.yaml, or a file path): `backend` (local | slurm),
`max_parallel` (local), per-stage resources, and `slots` (device slot -> resources). An eval
job's resources are the eval stage's, overlaid by its slot's, overlaid by the spec's
`resources.eval`. Every slot a spec's protocol names must be in `slots`, checked before submission.
SLURM sites also set: `setup` (shell lines every job runs first, e.g. `module load cuda`),
`array_parallelism` (array tasks running at once), `max_jobs` (jobs of one sweep in the queue at
once; a later launch submits the rest), `requeue` (times a preempted or timed-out job is requeued)
and `max_array_size` (the cluster's MaxArraySize; arrays are cut below it). `eval_plan` holds the
figures evaluation jobs are sized from (sweeps.eval_sizing).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import did_you_mean
from harness.io import load_yaml
from sweeps.eval_sizing import PlanFigures, parse_plan
from sweeps.resources import RESOURCE_KEYS, check_resources
from sweeps.spec import STAGES, SpecError, find_yaml

PROFILE_DIR = Path(__file__).parent / "profiles"
BACKENDS = ("local", "slurm")
TOP_KEYS = ("name", "backend", "description", "max_parallel", "stages", "slots", "setup", "array_parallelism",
            "max_jobs", "requeue", "max_array_size", "eval_plan")
# integer settings: least value, default
LIMITS = {"max_parallel": (1, 2), "array_parallelism": (1, 256), "max_jobs": (1, 5000), "requeue": (0, 3),
          "max_array_size": (2, 1001)}
__all__ = ["RESOURCE_KEYS", "Profile", "load_profile"]


@dataclass(frozen=True)
class Profile:
    name: str
    path: str
    backend: str
    max_parallel: int = 2
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    slots: dict[str, dict[str, Any]] = field(default_factory=dict)
    setup: tuple[str, ...] = ()
    array_parallelism: int = 256
    max_jobs: int = 5000
    requeue: int = 3
    max_array_size: int = 1001
    eval_plan: PlanFigures | None = None  # what evaluation jobs are sized from (sweeps.eval_sizing)

    def settings(self) -> dict[str, Any]:
        """What the backends read from the manifest."""
        return {"name": self.name, "path": self.path, "backend": self.backend, "max_parallel": self.max_parallel,
                "setup": list(self.setup), "array_parallelism": self.array_parallelism, "max_jobs": self.max_jobs,
                "requeue": self.requeue, "max_array_size": self.max_array_size}

    def resources(self, stage: str, slot: str | None = None, spec_overrides: dict | None = None) -> dict[str, Any]:
        out = dict(self.stages.get(stage, {}))
        if slot is not None:
            out.update(self.slots[slot])
        out.update((spec_overrides or {}).get(stage, {}))
        if stage in ("train", "cache") and "tasks_per_node" not in out and int(out.get("gpus") or 0) > 1:
            # one process per GPU: data-parallel training; a cache build sharded over the GPUs
            out["tasks_per_node"] = int(out["gpus"])
        return out

    def check_slots(self, slots: set[str], where: str) -> None:
        missing = sorted(slots - set(self.slots))
        if missing:
            raise SpecError(f"{where}: device slot '{missing[0]}' is not in cluster profile '{self.name}' "
                            f"(its slots: {', '.join(self.slots) or 'none'})")


def load_profile(name_or_path: str | Path = "local") -> Profile:
    p = find_yaml(name_or_path, PROFILE_DIR, "cluster profile", SpecError)
    where = str(p)
    data = load_yaml(p, "cluster profile", SpecError) or {}
    if not isinstance(data, dict):
        raise SpecError(f"{where}: a profile must be a mapping")
    for k in data:
        if k not in TOP_KEYS:
            hint = did_you_mean(k, TOP_KEYS, f" (valid: {', '.join(TOP_KEYS)})")
            raise SpecError(f"{where}: unknown profile key '{k}'{hint}")
    backend = data.get("backend", "local")
    if backend not in BACKENDS:
        raise SpecError(f"{where}: backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    stages = data.get("stages") or {}
    if not isinstance(stages, dict):
        raise SpecError(f"{where}: stages must be a mapping of stage -> resources")
    for s in stages:
        if s not in STAGES:
            raise SpecError(f"{where}: stages.{s}: unknown stage (stages: {', '.join(STAGES)})")
    ints = {}
    for key, (least, default) in LIMITS.items():
        value = data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise SpecError(f"{where}: {key} must be an integer >= {least}, got {value!r}")
        ints[key] = value
    setup = data.get("setup") or []
    if not isinstance(setup, list) or not all(isinstance(x, str) for x in setup):
        raise SpecError(f"{where}: setup must be a list of shell lines (e.g. ['module load cuda/12.4'])")
    slots = data.get("slots") or {}
    if not isinstance(slots, dict):
        raise SpecError(f"{where}: slots must be a mapping of device slot -> resources")
    return Profile(
        name=str(data.get("name", p.stem)), path=where, backend=backend,
        stages={s: check_resources(f"{where}: stages.{s}", b) for s, b in stages.items()},
        slots={str(s): check_resources(f"{where}: slots.{s}", b) for s, b in slots.items()},
        setup=tuple(setup), eval_plan=parse_plan(where, data.get("eval_plan")), **ints,
    )
