"""Config loading: presets and YAML files merged with dotted overrides into frozen dataclasses.

    cfg = load_config(preset="tiny", overrides=["train.steps=200", "align.weight=0"])

Unknown keys fail with the nearest valid name; a value of the wrong type names the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from functools import cache
from pathlib import Path
from typing import Any, Literal, Union

import yaml

from harness.config_schema import RunConfig
from harness.errors import ConfigError, ThawError, did_you_mean
from harness.io import load_yaml

PRESET_DIR = Path(__file__).parent / "presets"
DEFAULT_BENCHMARK = "tabletop-mini"  # config_schema's defaults are its setup
# Keys that say where things go or how they are run, never what is computed: a sweep cell's id
# leaves them out, a run resumes across them, and a finished run re-run with them changed is the
# same run. A key ending in "." covers its whole section. Everything else changes the result.
RESULT_NEUTRAL = ("name", "description", "out_dir", "track.", "align.cache", "train.device", "data.num_workers",
                  "train.strategy",  # DDP and FSDP compute the same steps, into the same checkpoints
                  "eval.device", "eval.client_python", "eval.workers", "eval.max_batch", "eval.max_wait_ms",
                  "eval.env_slots",
                  # what a reproduction runs around a run (its seeds, the teachers' corpus): a student's
                  # teacher is pinned by its cache's fingerprint, not by these
                  "reproduce")
# Keys added to the schema after the ids' key set was fixed (tests/golden/id_keys.txt), each with the value that
# computes what runs did before the key existed: at that value the key is left out of every id, so a new
# setting renames no finished job and a store keeps its results across the upgrade
# (tests/test_config_ids.py holds every new key to this).
ADDED_KEYS: dict[str, Any] = {}

__all__ = [
    "RunConfig",
    "apply_overrides",
    "config_to_dict",
    "from_dict",
    "list_presets",
    "load_config",
    "preset_dict",
    "first_result_difference",
    "read_yaml",
    "result_keys",
    "set_dotted",
    "with_benchmark",
]


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file '{path}' does not exist")
    data = load_yaml(path, "config file", ConfigError) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping at top level, got {type(data).__name__}")
    return data


def _deep_merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def set_dotted(data: dict[str, Any], dotted: str, value: Any, fresh: set[int] | None = None) -> None:
    """data["a"]["b"]["c"] = value for "a.b.c", making sections on the way; a value in the way fails.
    `fresh` (copy on write): the ids of the sections of `data` that are its own; any other section on
    the way is copied first (and added), so `data` may share its sections with a cached base."""
    node = data
    parts = dotted.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
            if fresh is not None:
                fresh.add(id(child))
        if not isinstance(child, dict):
            raise ConfigError(f"config key '{'.'.join(parts[: i + 1])}' is a value, not a section, "
                              f"so '{dotted}' does not exist")
        if fresh is not None and id(child) not in fresh:
            child = node[part] = dict(child)
            fresh.add(id(child))
        node = child
    node[parts[-1]] = value


def _benchmark_of(data: dict[str, Any]) -> str:
    section = data.get("data")
    return str(section.get("benchmark", DEFAULT_BENCHMARK)) if isinstance(section, dict) else DEFAULT_BENCHMARK


def named_benchmark(layer: dict[str, Any]) -> str | None:
    """The benchmark a layer names: nested (`data: {benchmark: x}`) or dotted (`data.benchmark: x`)."""
    if "data.benchmark" in layer:
        return str(layer["data.benchmark"])
    section = layer.get("data")
    return str(section["benchmark"]) if isinstance(section, dict) and "benchmark" in section else None


def with_benchmark(below: dict[str, Any], benchmark: str | None) -> dict[str, Any]:
    """`below` with `benchmark`'s setup brought in (harness.benchmarks.records), when it names another one.

    Called beneath every layer that names a benchmark, so that layer's own keys (and every later
    layer's) win over the record, and the record wins over what the layers below said.
    """
    if benchmark is None or benchmark == _benchmark_of(below):
        return below
    from harness.benchmarks.records import get

    try:
        record = get(benchmark)
    except ThawError as exc:
        raise ConfigError(f"data.benchmark: {exc}") from None
    out = _deep_merge({}, below)
    for key, value in record.config_settings().items():
        set_dotted(out, key, value)
    set_dotted(out, "data.benchmark", benchmark)
    return out


@cache
def _preset_files() -> dict[str, Path]:
    return {p.stem: p for p in sorted(PRESET_DIR.glob("*.yaml"))}


def list_presets() -> dict[str, str]:
    """Preset name -> its one-line description."""
    return {name: str(read_yaml(path).get("description", "")) for name, path in _preset_files().items()}


def preset_dict(name: str, _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """A preset as a raw mapping, with its `base:` chain merged in (base first)."""
    files = _preset_files()
    if name not in files:
        hint = did_you_mean(name, files, f"; known presets: {', '.join(files)}")
        raise ConfigError(f"unknown preset '{name}'{hint}")
    if name in _seen:
        raise ConfigError(f"preset '{name}' inherits from itself through {' -> '.join(_seen)}")
    data = read_yaml(files[name])
    base = data.pop("base", None)
    below = preset_dict(str(base), (*_seen, name)) if base is not None else {}
    data = _deep_merge(with_benchmark(below, named_benchmark(data)), data)
    data.setdefault("name", name)
    return data


def _parse_override(text: str) -> tuple[list[str], Any]:
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override '{text}' must look like key.path=value, e.g. train.steps=200")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    except ValueError:  # an integer past Python's digit limit: no setting takes one that long
        raise ConfigError(f"{key.strip()}: the value has {len(raw.strip())} characters, more digits than any "
                          "setting takes; give a number in the field's range") from None
    return key.strip().split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Set `a.b.c=value` pairs in a nested mapping; values are parsed as YAML scalars/lists."""
    out = _deep_merge({}, data)
    for text in overrides:
        path, value = _parse_override(text)
        node = out
        for part in path[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node = child
        node[path[-1]] = value
    return out


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check `value` against the annotation `tp`; return it in the dataclass's own form."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a mapping of {tp.__name__} fields, got {value!r}")
        return from_dict(tp, value, where)
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where} must be {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            hint = did_you_mean(str(value), [str(c) for c in choices])
            raise ConfigError(f"{where} must be one of {', '.join(map(repr, choices))}, got {value!r}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be {_type_name(tp)}, got {value!r}")
        (item,) = typing.get_args(tp)[:1]
        return tuple(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} at {where}")


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_dict(cls: type, data: dict[str, Any], where: str = "") -> Any:
    """Build dataclass `cls` from a nested mapping, strictly."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _hints(cls)
    kwargs = {}
    for key, value in data.items():
        dotted = f"{where}.{key}" if where else str(key)
        if key not in fields:
            near = difflib.get_close_matches(str(key), fields, n=1, cutoff=0.5)
            prefix = f"{where}." if where else ""
            hint = f" (did you mean '{prefix}{near[0]}'?)" if near else f"; valid keys: {', '.join(fields)}"
            raise ConfigError(f"unknown config key '{dotted}'{hint}")
        kwargs[key] = _coerce(value, hints[key], dotted)
    return cls(**kwargs)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) suitable for YAML/JSON."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@cache  # a plan of 10^4 cells asks about the same few hundred keys
def _neutral(key: str) -> bool:
    return any(key == n or (n.endswith(".") and key.startswith(n)) or key.startswith(n + ".") for n in RESULT_NEUTRAL)


def result_keys(config: dict[str, Any]) -> dict[str, Any]:
    """A config as flat dotted keys, without the RESULT_NEUTRAL ones and the ADDED_KEYS at the value that
    computes what runs did before them: what decides the result."""
    return {k: v for k, v in _flatten(config).items()
            if not _neutral(k) and not (k in ADDED_KEYS and v == ADDED_KEYS[k])}


def first_result_difference(a: dict[str, Any], b: dict[str, Any]) -> tuple[str, Any, Any] | None:
    """(key, value in a, value in b) for the first result-changing key that differs, else None."""
    fa, fb = result_keys(a), result_keys(b)
    for key in sorted(set(fa) | set(fb)):
        if fa.get(key) != fb.get(key):
            return key, fa.get(key), fb.get(key)
    return None


def load_config(
    preset: str | None = None,
    file: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
) -> RunConfig:
    """Preset, then file, then overrides, each layered on the last; validated at the end."""
    data: dict[str, Any] = {}
    if preset is not None:
        data = preset_dict(preset)
    if file is not None:
        layer = read_yaml(file)
        data = _deep_merge(with_benchmark(data, named_benchmark(layer)), layer)
    data.pop("base", None)
    named = [value for path, value in map(_parse_override, overrides) if path == ["data", "benchmark"]]
    data = apply_overrides(with_benchmark(data, str(named[-1]) if named else None), overrides)
    cfg = from_dict(RunConfig, data)
    validate(cfg)
    return cfg


def validate(cfg: RunConfig, checked: frozenset[str] = frozenset()) -> None:
    """Declared ranges (harness.config_ranges; `checked`: sections whose object passed them already),
    then checks that single fields cannot express."""
    from harness.config_ranges import check_ranges

    check_ranges(cfg, checked)
    cfg.align.checked("config")
    if cfg.model.head.hidden % cfg.model.head.heads:
        raise ConfigError(
            f"model.head.hidden ({cfg.model.head.hidden}) must be divisible by model.head.heads ({cfg.model.head.heads})"
        )
    head = cfg.model.head
    if head.kind == "gr00t_n15":
        g = head.gr00t
        if g.add_pos_embed and head.chunk > g.max_seq_len:
            raise ConfigError(f"model.head.chunk ({head.chunk}) exceeds model.head.gr00t.max_seq_len ({g.max_seq_len}), "
                              "the rows of GR00T's action position embedding")
        tokens = int(g.use_state) + g.future_tokens + head.chunk
        if g.block_positions == "sinusoidal" and tokens > g.max_block_positions:
            raise ConfigError(f"GR00T's DiT sequence (state + {g.future_tokens} future tokens + {head.chunk} actions = "
                              f"{tokens}) exceeds model.head.gr00t.max_block_positions ({g.max_block_positions})")
    if cfg.train.batch_size % cfg.train.per_device_batch:
        raise ConfigError(
            f"train.batch_size ({cfg.train.batch_size}) must be a multiple of train.per_device_batch "
            f"({cfg.train.per_device_batch})"
        )
