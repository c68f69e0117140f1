"""Cells: a spec's axes crossed (and zipped, included, excluded) into resolved, validated configs.

A cell's id is a hash of its resolved config, leaving out what does not change the result
(harness.config.RESULT_NEUTRAL: names, where things go, the cache path the sweep injects), so the same
config planned by two sweeps is the same cell, and editing an unrelated axis never renames one.
Its name is for people: the axis labels, e.g. `student=internvl-1b,weight=0.5`.

A cell is what a sweep aggregates (its protocol included); its stages have ids of their own, each the
hash of what decides that stage's output and nothing else (`train_id`, `eval_id`): a training does not
depend on how its checkpoint is later evaluated, so two cells that differ only in their protocol (Table
IV's 0.8B GR1 cells and Table II's) share one training, and an evaluation (checkpoint, eval seed, slot,
eval settings) shared by two protocols runs once. A training's and a cache's ids include what the
dataset and the teacher's weights hold (harness.integrity.content_id), so a teacher retrained in place
is a new cache rather than a stale one reused.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any

from harness.config import (
    config_to_dict,
    from_dict,
    named_benchmark,
    preset_dict,
    result_keys,
    set_dotted,
    validate,
    with_benchmark,
)
from harness.config_schema import RunConfig
from harness.errors import ConfigError
from harness.eval.protocol import protocol_runs
from harness.integrity import content_id
from sweeps.spec import SpecError, SweepSpec


@dataclass(frozen=True)
class CacheKey:
    """What one teacher cache is built from; cells sharing it share one cache job."""

    id: str
    teacher: str
    weights: str
    layer: Any
    clip_frames: int
    image_size: int
    dtype: str
    dataset: str | None
    views: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "teacher": self.teacher, "weights": self.weights, "layer": self.layer,
                "clip_frames": self.clip_frames, "image_size": self.image_size, "dtype": self.dtype,
                "dataset": self.dataset, "views": list(self.views)}


@dataclass(frozen=True)
class Cell:
    id: str
    name: str
    labels: dict[str, str]
    config: dict[str, Any]  # resolved RunConfig as a plain dict
    cache: CacheKey | None
    protocol: tuple[tuple[int, str], ...]  # (eval seed, device slot) runs
    train: str = ""  # the training's id (train_id): shared by every cell whose training inputs are equal
    evaluation: str = ""  # the evaluation settings' id (eval_id); one eval job per (evaluation, seed, slot)

    def get(self, dotted: str) -> Any:
        node: Any = self.config
        for part in dotted.split("."):
            node = node[part]
        return node


def digest(obj: Any, n: int = 10) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:n]


def cell_id(config: dict[str, Any]) -> str:
    """The hash of what decides the result (harness.config.RESULT_NEUTRAL keys left out)."""
    return "c" + digest(result_keys(config))


# keys that say how a checkpoint is evaluated: none of them changes what a training produces
EVAL_PREFIX = "eval."
# the protocol (which eval seeds and device slots) lists the evaluations; each evaluation is one of them
PROTOCOL_KEYS = ("eval.seeds", "eval.device_slots")


def section_digests(config: dict[str, Any]) -> dict[str, str]:
    """{section: hash of its result keys} for every section of `config` but tracking (all neutral),
    the top-level values under "" (names and paths are neutral and left out): what the stage ids hash,
    a section at a time, so a plan hashes each distinct section once."""
    out = {name: digest(result_keys({name: value}), 16) for name, value in config.items()
           if isinstance(value, dict) and name != "track"}
    out[""] = digest(result_keys({k: v for k, v in config.items() if not isinstance(v, dict)}), 16)
    held = content_id(config.get("data", {}).get("dataset"))
    if held is not None:  # what the dataset holds, beside its path (integrity.content_id)
        out["dataset"] = held
    return out


def _eval_digest(config: dict[str, Any]) -> str:
    """The eval section's hash without the protocol (the seeds and slots it lists are not one evaluation's)."""
    keys = {k: v for k, v in result_keys({"eval": config["eval"]}).items() if k not in PROTOCOL_KEYS}
    return digest(keys, 16)


def train_id(config: dict[str, Any], cache: CacheKey | None, digests: dict[str, str] | None = None) -> str:
    """The hash of what decides a training's checkpoint: model, data, align, train (seed included),
    what the dataset holds (section_digests) and the teacher cache it reads (by the cache's own id: the
    sweep injects its path), not eval.*, names or tracking tags. `digests`: section_digests(config)
    where the caller has them."""
    d = section_digests(config) if digests is None else digests
    body = {name: value for name, value in d.items() if name != "eval"}
    if cache is not None:
        body["cache"] = cache.id
    elif config["align"].get("cache"):  # a cache the spec names by path is known by its path
        body["cache"] = str(config["align"]["cache"])
    return "t" + digest(body)


def eval_id(train: str, config: dict[str, Any], eval_digest: str | None = None) -> str:
    """The hash of what decides one evaluation's episodes besides its seed and slot: the training it
    evaluates and the eval settings, not the protocol that lists the (seed, slot) runs."""
    return "e" + digest({"train": train, "eval": _eval_digest(config) if eval_digest is None else eval_digest})


_NO_KEYS = digest({}, 16)


class _Sections:
    """Each distinct config section built, checked and made plain once per plan: a grid's cells differ
    in a few sections (train, align), and a 10^4-cell plan must not rebuild the same model section 10^4
    times. Cells share the plain section dicts (nothing mutates them; the tracking section, which is
    per cell, is copied), so the manifest stores each once (sweeps.manifest)."""

    def __init__(self):
        self._built: dict[tuple[str, str], tuple[Any, dict[str, Any]]] = {}
        self._by_id: dict[int, tuple[Any, dict[str, Any]]] = {}  # sections of the cached presets themselves
        self._ranges_checked: set[int] = set()
        self._digests: dict[int, str] = {}
        self._texts: dict[int, str] = {}
        self._eval_digests: dict[int, str] = {}
        self._contents: dict[Any, str | None] = {}  # dataset path -> integrity.content_id
        from harness.config import _hints

        self._hints = _hints(RunConfig)
        self._sections = [(k, tp) for k, tp in self._hints.items() if dataclasses.is_dataclass(tp)]

    def config(self, data: dict[str, Any], fresh: set[int]) -> tuple[RunConfig, dict[str, Any]]:
        """(RunConfig, its plain dict) of a nested mapping, as from_dict + validate + config_to_dict.
        `fresh`: the ids of the sections this cell set keys in (set_dotted); the others are a cached
        preset's own, known by identity."""
        parts, plain = {}, {}
        for key, tp in self._sections:
            value = data.get(key, {})
            if not isinstance(value, dict):
                raise ConfigError(f"{key} must be a mapping of {tp.__name__} fields, got {value!r}")
            # known by identity only while it is a cached preset's own section (alive for the plan)
            shared = key in data and id(value) not in fresh
            built = self._by_id.get(id(value)) if shared else None
            if built is None:
                memo = (key, json.dumps(value, sort_keys=True, default=str))
                if memo not in self._built:
                    obj = from_dict(tp, value, key)
                    self._built[memo] = (obj, config_to_dict(obj))
                built = self._built[memo]
                if shared:
                    self._by_id[id(value)] = built
            parts[key], plain[key] = built
        rest = {k: v for k, v in data.items() if k not in parts}
        cfg = dataclasses.replace(from_dict(RunConfig, rest), **parts)
        checked = frozenset(k for k, obj in parts.items() if id(obj) in self._ranges_checked)
        validate(cfg, checked)
        self._ranges_checked.update(id(obj) for obj in parts.values())
        config = {f.name: plain[f.name] if f.name in plain else getattr(cfg, f.name) for f in dataclasses.fields(RunConfig)}
        # labelled per cell below; a flat section of scalars and lists, so this is a deep copy
        config["track"] = {k: list(v) if isinstance(v, list) else v for k, v in config["track"].items()}
        return cfg, config

    def _text(self, name: str, value: dict[str, Any]) -> str:
        """The JSON text of a shared section's sorted result keys without its braces, made once: the
        cell id hashes the sections' texts joined, a stage id each section's digest of its own."""
        text = self._texts.get(id(value))
        if text is None:
            text = self._texts[id(value)] = json.dumps(result_keys({name: value}), sort_keys=True, default=str)[1:-1]
        return text

    def digests(self, config: dict[str, Any]) -> tuple[dict[str, str], str]:
        """(section_digests(config), the eval section's digest without the protocol), each shared
        section hashed once (digest() of a section's result keys is the hash of its text in braces)."""
        out = {}
        for name, value in config.items():
            if isinstance(value, dict) and name != "track":
                d = self._digests.get(id(value))
                if d is None:
                    text = "{" + self._text(name, value) + "}"
                    d = self._digests[id(value)] = hashlib.sha256(text.encode()).hexdigest()[:16]
                out[name] = d
        top = result_keys({k: v for k, v in config.items() if not isinstance(v, dict)})
        out[""] = digest(top, 16) if top else _NO_KEYS  # the top-level keys are names and paths (neutral)
        dataset = config.get("data", {}).get("dataset")
        if dataset not in self._contents:  # a dataset's files are read once per plan, not once per cell
            self._contents[dataset] = content_id(dataset)
        if self._contents[dataset] is not None:
            out["dataset"] = self._contents[dataset]
        e = self._eval_digests.get(id(config["eval"]))
        if e is None:
            e = self._eval_digests[id(config["eval"])] = _eval_digest(config)
        return out, e

    def cell_id(self, config: dict[str, Any]) -> str:
        """cell_id(config), each shared section's part of the hashed text made once: the text of the
        sorted result keys is the sections' own sorted texts in section order, since every key of a
        section starts with its name and a dot."""
        parts = []
        for name, value in config.items():
            if name == "track":  # RESULT_NEUTRAL as a whole
                continue
            if not (isinstance(value, dict) and value) and result_keys({name: value}):
                return cell_id(config)  # a result key outside the sections: the plain definition
            if isinstance(value, dict) and value:
                text = self._text(name, value)
                if text:
                    parts.append((name, text))
        body = "{" + ", ".join(text for _, text in sorted(parts)) + "}"
        return "c" + hashlib.sha256(body.encode()).hexdigest()[:10]


class _Presets:
    """Preset mappings (with the benchmark a cell names brought in) made once per plan: a 10,000-cell
    plan must not re-read YAML or copy a whole preset per cell. A cell's layer is a shallow copy that
    set_dotted copies on write (`fresh`), so the cached mapping is never changed."""

    def __init__(self):
        self._cache: dict[tuple[str, str | None], dict[str, Any]] = {}

    def get(self, name: str, benchmark: str | None, fixed: list[tuple[str, Any]]) -> tuple[dict[str, Any], set[int]]:
        """A cell's layer over preset `name` with `benchmark` brought in and the keys every cell of the
        spec sets (`fixed`: the protocol, the spec's `set`) applied, these made once per plan."""
        if (name, benchmark) not in self._cache:
            data = copy.deepcopy(preset_dict(name))
            data.pop("base", None)
            data = with_benchmark(data, benchmark)
            for key, value in fixed:
                set_dotted(data, key, value)
            self._cache[(name, benchmark)] = data
        layer = dict(self._cache[(name, benchmark)])
        return layer, {id(layer)}


def _protocol(cfg: RunConfig) -> tuple[tuple[int, str], ...]:
    return tuple((int(s), str(d)) for s, d in protocol_runs(cfg))


def _cache_key(spec: SweepSpec, cfg: RunConfig, where: str,
               made: dict[tuple[Any, ...], CacheKey] | None = None) -> CacheKey | None:
    """The teacher cache a distilled cell needs; None for a baseline or an explicit align.cache.
    `made`: the keys made so far in this plan, by what decides them (10^4 cells share a few caches)."""
    if cfg.align.cache is not None:
        return None
    if made is not None:
        t = spec.teachers.get(cfg.align.teacher)
        memo = (cfg.align, cfg.model.image_size, cfg.data.dataset, cfg.model.views, cfg.data.benchmark,
                json.dumps(t, sort_keys=True, default=str))
        if memo not in made:
            made[memo] = _cache_key(spec, cfg, where)
        return made[memo]
    try:
        if cfg.align.checked("cache") is None:
            return None
    except ConfigError as exc:
        raise SpecError(f"{where}: {exc}") from None
    teacher = cfg.align.teacher
    if teacher not in spec.teachers:
        listed = ", ".join(spec.teachers) or "none"
        raise SpecError(f"{where}: needs teacher '{teacher}', but the spec's teachers: lists {listed}")
    t = spec.teachers[teacher]
    if teacher == "vjepa2-ac":  # D_t is the checkpoint's predictor width: a spec declaring another fails here
        from harness.teachers.vjepa2 import check_declared_dim

        check_declared_dim(t["weights"], cfg.align.teacher_dim, where)
    body = {"teacher": teacher, "weights": t["weights"], "layer": t.get("layer"),
            "clip_frames": int(t.get("clip_frames", 1)), "image_size": int(t.get("image_size", cfg.model.image_size)),
            "dtype": str(t.get("dtype", "float16")), "dataset": cfg.data.dataset, "views": list(cfg.model.views),
            "benchmark": cfg.data.benchmark}
    # what the weights and the dataset hold, beside their paths: a teacher retrained in place is a new cache
    for name, where_ in (("weights_content", t["weights"]), ("dataset_content", cfg.data.dataset)):
        held = content_id(where_)
        if held is not None:
            body[name] = held
    return CacheKey(id="k" + digest(body), teacher=teacher, weights=t["weights"], layer=t.get("layer"),
                    clip_frames=body["clip_frames"], image_size=body["image_size"], dtype=body["dtype"],
                    dataset=cfg.data.dataset, views=tuple(cfg.model.views))


def _matches(settings: dict[str, Any], rule: dict[str, Any]) -> bool:
    return all(k in settings and settings[k] == v for k, v in rule.items())


def expand(spec: SweepSpec) -> list[tuple[str, dict[str, str], dict[str, Any]]]:
    """(name, labels, settings) per cell, before configs are resolved: the crossed axes, then includes."""
    rows = []
    for combo in itertools.product(*[range(len(a.values)) for a in spec.axes]):
        settings: dict[str, Any] = {}
        labels: dict[str, str] = {}
        for ax, i in zip(spec.axes, combo, strict=True):
            settings.update(zip(ax.keys, ax.values[i], strict=True))
            labels[ax.name.split(".")[-1]] = ax.labels[i]
        rows.append((settings, labels))
    rows = [r for r in rows if not any(_matches(r[0], rule) for rule in spec.exclude)]
    for rule in spec.include:
        rows.append((dict(rule), {k.split(".")[-1]: json.dumps(v) if isinstance(v, list | dict) else
                                  (f"{v:g}" if isinstance(v, float) else str(v)) for k, v in rule.items()}))
    out = []
    for settings, labels in rows:
        name = ",".join(f"{k}={v}" for k, v in labels.items()) or "base"
        out.append((name, labels, settings))
    return out


def plan_cells(spec: SweepSpec) -> list[Cell]:
    """Every cell of `spec`, resolved and validated; a bad key or value fails naming spec and cell."""
    presets = _Presets()
    sections = _Sections()
    cells: dict[str, Cell] = {}
    caches: dict[tuple[Any, ...], CacheKey] = {}
    # the keys every cell sets (the protocol, then `set`) are applied once per preset; an axis that sets
    # one of them again wins, as it would applied after them
    fixed = ([("eval.seeds", list(spec.seeds))] if spec.seeds is not None else []) + (
        [("eval.device_slots", list(spec.device_slots))] if spec.device_slots is not None else []) + [
        (str(k), v) for k, v in spec.set.items() if k != "preset"]
    for name, labels, settings in expand(spec):
        where = f"{spec.path}: cell {name}"
        merged = {**spec.set, **settings}
        try:
            # the spec's keys are one layer over the preset: a benchmark it names brings its setup,
            # and what the spec sets explicitly wins over that
            data, fresh = presets.get(str(merged.pop("preset", spec.base)), named_benchmark(merged), fixed)
            data["name"] = f"{spec.name}.{name}"
            for key, value in settings.items():
                if key != "preset":
                    set_dotted(data, str(key), value, fresh)
            cfg, config = sections.config(data, fresh)
            protocol = _protocol(cfg)
        except ConfigError as exc:
            raise SpecError(f"{where}: {exc}") from None
        # the tracking labels set below are RESULT_NEUTRAL: the ids' inputs stay as they are
        cid = sections.cell_id(config)
        if cid in cells:  # an include that repeats a crossed cell
            continue
        # tracking labels every run of the cell (wandb group, results-store tags)
        config["track"]["group"] = cid
        config["track"]["tags"] = [f"sweep={spec.name}", f"cell={cid}"] + ([f"study={spec.study}"] if spec.study else [])
        if spec.dry_run:  # every run of a dry cell says so, and which real cell it stands for
            real = spec.dry_run.get("cells", {}).get(name)
            config["track"]["tags"] += ["dry_run=1", f"dry_run_of={spec.dry_run.get('of')}"] + (
                [f"paper_cell={real}"] if real else [])
        cache = _cache_key(spec, cfg, where, caches)
        digests, eval_digest = sections.digests(config)
        tid = train_id(config, cache, digests)
        cells[cid] = Cell(cid, name, labels, config, cache, protocol, tid, eval_id(tid, config, eval_digest))
    if not cells:
        raise SpecError(f"{spec.path}: the spec plans no cells (every cell was excluded)")
    return list(cells.values())
