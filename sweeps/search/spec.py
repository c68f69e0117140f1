"""Search specs: YAML naming a base preset, a search space over config keys, and an objective.

    name: tiny-lambda
    preset: tiny
    overrides: [train.steps=60]
    space:
      align.weight: {type: float, low: 0.05, high: 2.0, log: true}
      align.projector_hidden: {type: categorical, choices: [32, 64, 128]}
      train.warmup_steps: {type: int, low: 0, high: 20}
    objective: {metric: val_action_mse, direction: minimize}
    trials: 8
    workers: 2
    sampler: tpe          # tpe | random | grid (grid needs categorical/step-ed ranges)
    pruner: median        # median | none
    storage: auto         # auto | sqlite | journal | an RDB URL (postgresql://...)
    seed: 0

Every key of the space and of overrides is checked against the config schema before
anything runs, with the same messages as `thaw config`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from harness.config import apply_overrides, from_dict, load_config, preset_dict
from harness.config_schema import RunConfig
from harness.errors import ConfigError, ThawError, did_you_mean
from harness.io import load_yaml
from sweeps.spec import find_yaml

SPEC_DIR = Path(__file__).parent / "specs"
TYPES = ("float", "int", "categorical")
METRICS = {"val_action_mse": "minimize"}
SAMPLERS = ("tpe", "random", "grid")
PRUNERS = ("median", "none")
SPEC_KEYS = ("name", "description", "preset", "overrides", "space", "objective", "trials", "workers", "sampler",
             "pruner", "storage", "seed", "max_failures")


class SearchSpecError(ThawError):
    pass


@dataclass(frozen=True)
class Param:
    key: str
    type: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple = ()


@dataclass(frozen=True)
class SearchSpec:
    name: str
    preset: str
    path: str
    space: tuple[Param, ...]
    overrides: tuple[str, ...] = ()
    metric: str = "val_action_mse"
    direction: str = "minimize"
    trials: int = 8
    workers: int = 2
    sampler: str = "tpe"
    pruner: str = "median"
    storage: str = "auto"
    seed: int = 0
    max_failures: int = 3
    description: str = ""

    def trial_overrides(self, params: dict[str, Any]) -> list[str]:
        return [*self.overrides, *(f"{k}={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()}"
                                   for k, v in params.items())]

    def trial_config(self, params: dict[str, Any], name: str) -> RunConfig:
        return load_config(self.preset, overrides=[*self.trial_overrides(params), f"name={name}"])

    def grid(self) -> dict[str, list]:
        out = {}
        for p in self.space:
            if p.type == "categorical":
                out[p.key] = list(p.choices)
            elif p.step is not None:
                n = int(round((p.high - p.low) / p.step)) + 1
                out[p.key] = [p.low + i * p.step if p.type == "float" else int(p.low + i * p.step) for i in range(n)]
            else:
                raise SearchSpecError(f"sampler grid needs 'step' or 'choices' for {p.key}")
        return out


def _one_of(value, options, where) -> str:
    if value not in options:
        hint = did_you_mean(str(value), options)
        raise SearchSpecError(f"{where} must be one of {', '.join(options)}, got {value!r}{hint}")
    return value


def _count(data: dict, key: str, default: int, where: str, low: int = 1) -> int:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise SearchSpecError(f"{where}: {key} must be an integer >= {low}, got {value!r}")
    return value


def _param(key: str, body: Any, where: str) -> Param:
    if not isinstance(body, dict):
        raise SearchSpecError(f"{where}: space.{key} must be a mapping like {{type: float, low: 0.1, high: 1}}")
    bad = [k for k in body if k not in ("type", "low", "high", "log", "step", "choices")]
    if bad:
        raise SearchSpecError(f"{where}: space.{key} has unknown field '{bad[0]}' (type, low, high, log, step, choices)")
    kind = _one_of(body.get("type"), TYPES, f"{where}: space.{key}.type")
    if kind == "categorical":
        choices = body.get("choices")
        if not isinstance(choices, list) or not choices:
            raise SearchSpecError(f"{where}: space.{key} needs a non-empty list of choices")
        return Param(key, kind, choices=tuple(choices))
    low, high = body.get("low"), body.get("high")
    if not isinstance(low, int | float) or not isinstance(high, int | float) or low > high:
        raise SearchSpecError(f"{where}: space.{key} needs numbers low <= high, got low={low!r} high={high!r}")
    log = bool(body.get("log", False))
    if log and low <= 0:
        raise SearchSpecError(f"{where}: space.{key} is log-scale, so low must be > 0 (got {low})")
    step = body.get("step")
    if step is not None and (isinstance(step, bool) or not isinstance(step, int | float) or not step > 0
                             or not math.isfinite(step)):
        raise SearchSpecError(f"{where}: space.{key}.step must be a number > 0, got {step!r}")
    if not all(math.isfinite(v) for v in (low, high)):
        raise SearchSpecError(f"{where}: space.{key} needs finite low and high, got low={low!r} high={high!r}")
    return Param(key, kind, float(low) if kind == "float" else int(low), float(high) if kind == "float" else int(high),
                 log, step)


def _check_keys(spec: SearchSpec) -> None:
    """Resolve the config at one point of the space: unknown keys and bad types fail here."""
    from harness.config_ranges import RANGES

    probe = {p.key: (p.choices[0] if p.type == "categorical" else p.low) for p in spec.space}
    try:
        from_dict(RunConfig, apply_overrides(preset_dict(spec.preset), spec.trial_overrides(probe)))
    except ConfigError as exc:
        raise SearchSpecError(f"{spec.path}: {exc}") from None
    # both ends of a numeric range, and every choice, against the field's own range: a space that
    # reaches outside it would run trials before the first one out of range failed
    for p in spec.space:
        rng = RANGES.get(p.key)
        values = list(p.choices) if p.type == "categorical" else [p.low, p.high]
        bad = next((v for v in values if rng is not None and isinstance(v, int | float) and not isinstance(v, bool)
                    and not rng.holds(float(v))), None)
        if bad is not None:
            raise SearchSpecError(f"{spec.path}: space.{p.key} reaches {bad!r}, outside the field's range "
                                  f"({p.key} must be {rng.text()})")


def load_search_spec(name_or_path: str | Path) -> SearchSpec:
    p = find_yaml(name_or_path, SPEC_DIR, "search spec", SearchSpecError)
    data = load_yaml(p, "search spec", SearchSpecError) or {}
    where = str(p)
    if not isinstance(data, dict):
        raise SearchSpecError(f"{where}: a search spec must be a mapping")
    for k in data:
        if k not in SPEC_KEYS:
            raise SearchSpecError(f"{where}: unknown key '{k}'{did_you_mean(k, SPEC_KEYS)}")
    space = data.get("space") or {}
    if not isinstance(space, dict) or not space:
        raise SearchSpecError(f"{where}: space must name at least one config key to search")
    objective = data.get("objective") or {}
    if not isinstance(objective, dict):
        raise SearchSpecError(f"{where}: objective must be a mapping like {{metric: val_action_mse, direction: "
                              f"minimize}}, got {type(objective).__name__}")
    metric = _one_of(objective.get("metric", "val_action_mse"), list(METRICS), f"{where}: objective.metric")
    spec = SearchSpec(
        name=str(data.get("name", p.stem)), preset=str(data.get("preset", "tiny")), path=where,
        space=tuple(_param(k, v, where) for k, v in space.items()),
        overrides=tuple(data.get("overrides") or ()), metric=metric,
        direction=_one_of(objective.get("direction", METRICS[metric]), ["minimize", "maximize"],
                          f"{where}: objective.direction"),
        trials=_count(data, "trials", 8, where), workers=_count(data, "workers", 2, where),
        sampler=_one_of(data.get("sampler", "tpe"), SAMPLERS, f"{where}: sampler"),
        pruner=_one_of(data.get("pruner", "median"), PRUNERS, f"{where}: pruner"),
        storage=str(data.get("storage", "auto")), seed=_count(data, "seed", 0, where, low=0),
        max_failures=_count(data, "max_failures", 3, where, low=0), description=str(data.get("description", "")),
    )
    _check_keys(spec)
    if spec.sampler == "grid":
        spec.grid()
    return spec
