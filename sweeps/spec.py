"""Sweep specs: the ablation grid as data (YAML under sweeps/specs/).

    name: paper-students            # also the sweep's folder name
    table: IV                       # the paper table the sweep fills (paper_tables id)
    study: students                 # tag the results store selects on (see harness/results.py)
    base: paper-qwen35-0.8b         # a harness preset
    set: {data.benchmark: robocasa-gr1}          # dotted keys applied to every cell
    axes:                           # crossed with each other, in this order
      student:                      # a zipped group: its keys move together, one row per value
        preset: [paper-qwen35-0.8b, paper-internvl-1b, paper-qwen3vl-4b]
        labels: [qwen35-0.8b, internvl-1b, qwen3vl-4b]
      align.weight: [0.0, 0.5]      # a single key: the axis name is the config key
    include: [{align.weight: 1.0}]  # extra cells: base + these keys
    exclude: [{align.weight: 0.0, preset: paper-qwen3vl-4b}]   # drop cells matching all keys
    protocol: {seeds: [0, 1], device_slots: [a100, rtx5090]}  # eval.seeds x eval.device_slots
    teachers: {cosmos3-nano: {weights: weights/cosmos3-nano, layer: 24}}   # how to build caches
    resources: {train: {gpus: 4, time_min: 2880}}  # per-stage overrides over the cluster profile
    dry_run: {of: paper-main, cells: {...}}   # written by `--dry-scale` (sweeps.dry), never by hand

`preset` may appear wherever a config key may: it switches the cell's base preset.
Everything is checked here or in `sweeps.cells` before anything is submitted; an error is one
line naming the spec file and the offending key.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import ThawError, did_you_mean
from harness.io import load_yaml
from sweeps.resources import check_resources

SPEC_DIR = Path(__file__).parent / "specs"
TOP_KEYS = ("name", "description", "table", "study", "base", "set", "axes", "include", "exclude",
            "protocol", "teachers", "resources", "dry_run")
STAGES = ("cache", "train", "eval", "aggregate")
# a sweep's name is its folder under --root: one plain path component, none of the root's shared folders
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
SHARED_FOLDERS = ("caches", "runs", "state", "results")


class SpecError(ThawError):
    """A sweep spec is malformed; the message names the file and the key."""


@dataclass(frozen=True)
class Axis:
    """One crossed dimension: `keys` move together; `values[i]` is the i-th setting of all keys."""

    name: str
    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    labels: tuple[str, ...]


@dataclass(frozen=True)
class SweepSpec:
    name: str
    path: str
    base: str
    description: str = ""
    table: str | None = None
    study: str | None = None
    set: dict[str, Any] = field(default_factory=dict)
    axes: tuple[Axis, ...] = ()
    include: tuple[dict[str, Any], ...] = ()
    exclude: tuple[dict[str, Any], ...] = ()
    seeds: tuple[int, ...] | None = None
    device_slots: tuple[str, ...] | None = None
    teachers: dict[str, dict[str, Any]] = field(default_factory=dict)
    resources: dict[str, dict[str, Any]] = field(default_factory=dict)
    digest: str = ""
    # a dry-scale spec (sweeps.dry): {"of": real sweep, "cells": {cell name: real cell id}, ...}
    dry_run: dict[str, Any] = field(default_factory=dict)


def list_specs() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SPEC_DIR.glob("*.yaml"))}


def find_yaml(name_or_path: str | Path, folder: Path, what: str, error: type[Exception]) -> Path:
    """A YAML file by path, or a shipped one by its name (the file stem) in `folder`."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = {q.stem: q for q in sorted(folder.glob("*.yaml"))}
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    hint = did_you_mean(name_or_path, shipped, f"; shipped: {', '.join(shipped)}")
    raise error(f"no {what} '{name_or_path}': not a file and not a shipped {what}{hint}")


def resolve_spec_path(name_or_path: str | Path) -> Path:
    """A spec by file path, or by name under sweeps/specs/."""
    return find_yaml(name_or_path, SPEC_DIR, "sweep spec", SpecError)


def _label(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return "+".join(map(_label, value))
    return str(value)


def _mapping(where: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SpecError(f"{where} must be a mapping, got {type(value).__name__}")
    return value


def _axis(where: str, name: str, body: Any) -> Axis:
    if isinstance(body, list):  # single key: name is the config key
        if not body:
            raise SpecError(f"{where}: axis '{name}' is empty (give it at least one value)")
        return Axis(name, (name,), tuple((v,) for v in body), tuple(_label(v) for v in body))
    if not isinstance(body, dict):
        raise SpecError(f"{where}: axis '{name}' must be a list of values or a mapping of zipped keys")
    body = dict(body)
    labels = body.pop("labels", None)
    if not body:
        raise SpecError(f"{where}: axis '{name}' names no keys")
    lengths = {}
    for key, vals in body.items():
        if not isinstance(vals, list):
            raise SpecError(f"{where}: axis '{name}' key '{key}' must be a list of values")
        if not vals:
            raise SpecError(f"{where}: axis '{name}' key '{key}' is empty (give it at least one value)")
        lengths[key] = len(vals)
    if len(set(lengths.values())) != 1:
        raise SpecError(f"{where}: zipped axis '{name}' needs lists of one length, got "
                        + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
    n = next(iter(lengths.values()))
    keys = tuple(body)
    values = tuple(tuple(body[k][i] for k in keys) for i in range(n))
    if labels is None:
        labels = ["-".join(_label(v) for v in row) for row in values]
    if not isinstance(labels, list) or len(labels) != n:
        raise SpecError(f"{where}: axis '{name}' labels must be a list of {n} names")
    return Axis(name, keys, values, tuple(map(str, labels)))


def parse_spec(data: dict[str, Any], path: str = "<spec>") -> SweepSpec:
    if not isinstance(data, dict):
        raise SpecError(f"{path}: a sweep spec must be a mapping")
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        hint = did_you_mean(unknown[0], TOP_KEYS, f"; valid keys: {', '.join(TOP_KEYS)}")
        raise SpecError(f"{path}: unknown spec key '{unknown[0]}'{hint}")
    for key in ("name", "base"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise SpecError(f"{path}: '{key}' is required (a string)")
    if not NAME.match(data["name"]) or data["name"] in SHARED_FOLDERS:
        raise SpecError(f"{path}: name {data['name']!r} must be one folder name under --root (letters, digits, "
                        f"'.', '_', '-'; not starting with '.' or '-'; not {', '.join(SHARED_FOLDERS)})")
    axes_raw = _mapping(f"{path}: axes", data.get("axes"))
    axes = tuple(_axis(path, str(n), b) for n, b in axes_raw.items())
    seen: dict[str, str] = {}
    for ax in axes:
        for k in ax.keys:
            if k in seen:
                raise SpecError(f"{path}: key '{k}' is on two axes ('{seen[k]}' and '{ax.name}')")
            seen[k] = ax.name

    def rules(key: str) -> tuple[dict[str, Any], ...]:
        raw = data.get(key) or []
        if not isinstance(raw, list) or not all(isinstance(r, dict) and r for r in raw):
            raise SpecError(f"{path}: '{key}' must be a list of non-empty mappings of config keys to values")
        return tuple(raw)

    protocol = _mapping(f"{path}: protocol", data.get("protocol"))
    bad = [k for k in protocol if k not in ("seeds", "device_slots")]
    if bad:
        raise SpecError(f"{path}: unknown protocol key '{bad[0]}' (valid: seeds, device_slots)")
    for k in ("seeds", "device_slots"):
        if k in protocol and (not isinstance(protocol[k], list) or not protocol[k]):
            raise SpecError(f"{path}: protocol.{k} must be a non-empty list")
    teachers = _mapping(f"{path}: teachers", data.get("teachers"))
    for t, body in teachers.items():
        body = _mapping(f"{path}: teachers.{t}", body)
        bad = [k for k in body if k not in ("weights", "layer", "clip_frames", "image_size", "dtype")]
        if bad:
            raise SpecError(f"{path}: teachers.{t}: unknown key '{bad[0]}' "
                            "(valid: weights, layer, clip_frames, image_size, dtype)")
        if not isinstance(body.get("weights"), str):
            raise SpecError(f"{path}: teachers.{t}.weights is required (the teacher's local weights folder)")
    resources = _mapping(f"{path}: resources", data.get("resources"))
    for stage, body in resources.items():
        if stage not in STAGES:
            raise SpecError(f"{path}: resources.{stage}: unknown stage (stages: {', '.join(STAGES)})")
        check_resources(f"{path}: resources.{stage}", body)
    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return SweepSpec(
        name=data["name"], path=path, base=data["base"], description=str(data.get("description", "")),
        table=None if data.get("table") is None else str(data["table"]),
        study=data.get("study"), set=_mapping(f"{path}: set", data.get("set")), axes=axes,
        include=rules("include"), exclude=rules("exclude"),
        seeds=tuple(protocol["seeds"]) if "seeds" in protocol else None,
        device_slots=tuple(map(str, protocol["device_slots"])) if "device_slots" in protocol else None,
        teachers={str(k): dict(v) for k, v in teachers.items()},
        resources={k: dict(_mapping(f"{path}: resources.{k}", v)) for k, v in resources.items()},
        digest=digest, dry_run=dict(_mapping(f"{path}: dry_run", data.get("dry_run"))),
    )


def load_spec(name_or_path: str | Path) -> SweepSpec:
    path = resolve_spec_path(name_or_path)
    return parse_spec(load_yaml(path, "sweep spec", SpecError), str(path))
