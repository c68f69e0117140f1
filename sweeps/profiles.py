"""Cluster profiles: where each stage runs, and which resources each protocol device slot maps to.

A profile is YAML (sweeps/profiles/*.yaml, or a file path): `backend` (local | slurm),
`max_parallel` (local), per-stage resources, and `slots` (device slot -> resources). An eval
job's resources are the eval stage's, overlaid by its slot's, overlaid by the spec's
`resources.eval`. Every slot a spec's protocol names must be in `slots`, checked before submission.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from harness.errors import did_you_mean
from sweeps.spec import STAGES, SpecError, find_yaml

PROFILE_DIR = Path(__file__).parent / "profiles"
BACKENDS = ("local", "slurm")
RESOURCE_KEYS = ("partition", "constraint", "gres", "gpus", "cpus", "mem_gb", "time_min", "account", "qos", "nodes",
                 "tasks_per_node")


@dataclass(frozen=True)
class Profile:
    name: str
    path: str
    backend: str
    max_parallel: int = 2
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    slots: dict[str, dict[str, Any]] = field(default_factory=dict)

    def resources(self, stage: str, slot: str | None = None, spec_overrides: dict | None = None) -> dict[str, Any]:
        out = dict(self.stages.get(stage, {}))
        if slot is not None:
            out.update(self.slots[slot])
        out.update((spec_overrides or {}).get(stage, {}))
        if stage == "train" and "tasks_per_node" not in out and int(out.get("gpus") or 0) > 1:
            out["tasks_per_node"] = int(out["gpus"])  # data-parallel training: one process per GPU
        return out

    def check_slots(self, slots: set[str], where: str) -> None:
        missing = sorted(slots - set(self.slots))
        if missing:
            raise SpecError(f"{where}: device slot '{missing[0]}' is not in cluster profile '{self.name}' "
                            f"(its slots: {', '.join(self.slots) or 'none'})")


def _resources(where: str, body: Any) -> dict[str, Any]:
    if body is None:
        return {}
    if not isinstance(body, dict):
        raise SpecError(f"{where} must be a mapping of resources")
    for key in body:
        if key not in RESOURCE_KEYS:
            hint = did_you_mean(key, RESOURCE_KEYS, f"; valid: {', '.join(RESOURCE_KEYS)}")
            raise SpecError(f"{where}: unknown resource '{key}'{hint}")
    return dict(body)


def load_profile(name_or_path: str | Path = "local") -> Profile:
    p = find_yaml(name_or_path, PROFILE_DIR, "cluster profile", SpecError)
    data = yaml.safe_load(p.read_text()) or {}
    where = str(p)
    if not isinstance(data, dict):
        raise SpecError(f"{where}: a profile must be a mapping")
    bad = [k for k in data if k not in ("name", "backend", "max_parallel", "stages", "slots", "description")]
    if bad:
        raise SpecError(f"{where}: unknown profile key '{bad[0]}' (valid: name, backend, max_parallel, stages, slots)")
    backend = data.get("backend", "local")
    if backend not in BACKENDS:
        raise SpecError(f"{where}: backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    stages = data.get("stages") or {}
    for s in stages:
        if s not in STAGES:
            raise SpecError(f"{where}: stages.{s}: unknown stage (stages: {', '.join(STAGES)})")
    max_parallel = data.get("max_parallel", 2)
    if not isinstance(max_parallel, int) or max_parallel < 1:
        raise SpecError(f"{where}: max_parallel must be an integer >= 1")
    for spec_res in (stages.get(s) or {} for s in stages):
        _resources(f"{where}: stages", spec_res)
    return Profile(
        name=str(data.get("name", p.stem)), path=where, backend=backend, max_parallel=max_parallel,
        stages={s: _resources(f"{where}: stages.{s}", b) for s, b in stages.items()},
        slots={str(s): _resources(f"{where}: slots.{s}", b) for s, b in (data.get("slots") or {}).items()},
    )
