"""The declared range of every numeric config field, checked where a config is loaded.

Types alone let `train.lr=-1` train and `train.steps=0` crash deep inside the loop; each
numeric field of `harness.config_schema` therefore has a row here (a test keeps the table
complete), and `check_ranges` refuses a value outside it in one line naming the key. Upper
bounds are generous: they catch a typo'd exponent (`steps=1e26`), not an ambitious run.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any

from harness.errors import ConfigError

SEED_MAX = 2**32 - 1  # numpy's legacy seeding (and most simulators) take 32-bit seeds
BIG = 10**9  # a bound on counts of steps/episodes: no run here gets near it


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float
    lo_open: bool = False  # lo itself is excluded (lr > 0)
    note: str = ""  # what the bounds mean, when not obvious

    def holds(self, v: float) -> bool:
        return math.isfinite(v) and (v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi

    def text(self) -> str:
        lo = f"> {self.lo:g}" if self.lo_open else f">= {self.lo:g}"
        return f"{lo} and <= {self.hi:g}" + (f" ({self.note})" if self.note else "")


def _r(lo, hi, lo_open=False, note=""):
    return Range(lo, hi, lo_open, note)


RANGES: dict[str, Range] = {
    # model
    "model.backbone.image_mean": _r(0, 1, note="per-channel mean of [0, 1] pixels"),
    "model.backbone.image_std": _r(0, 10, lo_open=True, note="per-channel std of [0, 1] pixels"),
    "model.head.hidden": _r(1, 65536),
    "model.head.layers": _r(1, 512),
    "model.head.heads": _r(1, 512),
    "model.head.mlp_ratio": _r(1, 64),
    "model.head.chunk": _r(1, 4096),
    "model.head.action_dim": _r(1, 4096),
    "model.head.state_dim": _r(1, 4096),
    "model.head.flow_steps": _r(1, 1000, note="Euler steps per action chunk"),
    "model.head.beta_alpha": _r(0, 1000, lo_open=True),
    "model.head.beta_beta": _r(0, 1000, lo_open=True),
    "model.head.beta_s": _r(0, 1, lo_open=True, note="GR00T's noise_s"),
    "model.head.gr00t.mlp_hidden": _r(1, 65536),
    "model.head.gr00t.output_dim": _r(1, 65536),
    "model.head.gr00t.future_tokens": _r(0, 4096),
    "model.head.gr00t.max_seq_len": _r(1, 65536, note="must cover model.head.chunk"),
    "model.head.gr00t.max_block_positions": _r(1, 65536),
    "model.head.gr00t.dropout": _r(0, 0.99, note="a probability"),
    "model.head.gr00t.timestep_buckets": _r(1, 10**6),
    "model.head.layer": _r(-4096, 4096, note="a hidden-state index"),
    "model.image_size": _r(8, 4096, note="pixels per side"),
    "model.max_instruction_tokens": _r(1, 65536),
    # align
    "align.weight": _r(0, 1000, note="lambda; 0 is the baseline"),
    "align.layer": _r(-4096, 4096, note="a hidden-state index"),
    "align.teacher_dim": _r(1, 65536),
    "align.projector_hidden": _r(0, 65536, note="0 sizes it to max(D_s, D_t)"),
    # data
    "data.episodes_per_task": _r(1, BIG),
    "data.num_workers": _r(0, 512),
    "data.seed": _r(0, SEED_MAX),
    "data.workers": _r(1, 512),
    "data.camera_size": _r(8, 4096, note="pixels per side"),
    "data.expert_noise": _r(0, 10),
    # train
    "train.steps": _r(1, BIG),
    "train.batch_size": _r(1, 10**7),
    "train.per_device_batch": _r(1, 10**6),
    "train.lr": _r(0, 10, lo_open=True),
    "train.backbone_lr": _r(0, 10, lo_open=True),
    "train.head_lr": _r(0, 10, lo_open=True),
    "train.projector_lr": _r(0, 10, lo_open=True),
    "train.weight_decay": _r(0, 100),
    "train.warmup_steps": _r(0, BIG),
    "train.min_lr_ratio": _r(0, 1),
    "train.grad_clip": _r(0, 1e9, note="0 turns clipping off"),
    "train.augment_shift": _r(0, 64, note="pixels; 0 turns the random shift off"),
    "train.seed": _r(0, SEED_MAX),
    "train.checkpoint_every": _r(1, BIG),
    "train.keep_last": _r(0, 10**6, note="0 keeps every checkpoint"),
    "train.log_every": _r(1, BIG),
    "train.val_fraction": _r(0, 0.9),
    "train.val_every": _r(0, BIG, note="0 turns validation off"),
    "train.val_samples": _r(1, 10**7),
    # eval
    "eval.seeds": _r(0, SEED_MAX),
    "eval.episodes_per_task": _r(1, BIG),
    "eval.replan_every": _r(1, 10**6),
    "eval.max_steps": _r(1, BIG),
    "eval.workers": _r(0, 512),
    "eval.shards": _r(1, 10**6),
    "eval.shard": _r(0, 10**6),
    "eval.max_batch": _r(1, 65536),
    "eval.max_wait_ms": _r(0, 60_000),
    "eval.env_slots": _r(1, 64),
    "eval.video_episodes": _r(0, 10**6),
    # reproduce
    "reproduce.train_seeds": _r(0, SEED_MAX),
    "reproduce.corpus_episodes_per_task": _r(1, BIG),
    "reproduce.corpus_max_steps": _r(1, BIG),
    "reproduce.corpus_seed": _r(0, SEED_MAX),
    "reproduce.teacher_steps": _r(1, BIG),
    "reproduce.teacher_horizon": _r(1, 10**6, note="frames ahead; the control teacher has none"),
    "reproduce.teacher_seed": _r(0, SEED_MAX),
}

# Sequences that must name at least one item (an empty list would silently run nothing)
NON_EMPTY = ("model.views", "eval.seeds", "eval.device_slots", "reproduce.train_seeds")
# Sequences whose items must differ (a view twice would feed one camera as two; a seed twice would
# count one evaluation as two replicates)
UNIQUE = ("model.views", "eval.seeds", "reproduce.train_seeds")


def _numeric(tp: Any) -> bool:
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple:
        return _numeric(args[0])
    if args and typing.get_origin(tp) is not typing.Literal:  # Optional / unions
        return any(_numeric(a) for a in args)
    return tp in (int, float)


def numeric_fields(cls: type, prefix: str = "") -> list[str]:
    """Dotted names of every int/float field (or sequence of them) of a config dataclass."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += numeric_fields(tp, f"{prefix}{f.name}.")
        elif _numeric(tp):
            out.append(f"{prefix}{f.name}")
    return out


def _get(cfg: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def check_ranges(cfg: Any, checked: frozenset[str] = frozenset()) -> None:
    """Refuse, in one line, the first numeric field of a RunConfig outside its declared range.
    `checked`: top-level sections (e.g. "model") whose very object was checked already (a sweep's cells
    share their equal sections, so a plan checks each distinct section once)."""
    for key in NON_EMPTY:
        if key.partition(".")[0] in checked:
            continue
        if not _get(cfg, key):
            raise ConfigError(f"{key} must name at least one item, got an empty list")
    for key in UNIQUE:
        items = list(_get(cfg, key))
        dup = next((v for i, v in enumerate(items) if v in items[:i]), None)
        if dup is not None:
            raise ConfigError(f"{key} names {dup!r} twice; each item may appear once, e.g. {key}={list(dict.fromkeys(items))}")
    for key, rng in RANGES.items():
        if key.partition(".")[0] in checked:
            continue
        value = _get(cfg, key)
        items = value if isinstance(value, tuple) else (value,)
        for i, v in enumerate(items):
            if v is None or isinstance(v, str) or isinstance(v, bool):
                continue
            if not rng.holds(float(v)):
                where = f"{key}[{i}]" if isinstance(value, tuple) else key
                raise ConfigError(f"{where} must be {rng.text()}, got {v!r}")
    if cfg.eval.shard >= cfg.eval.shards:
        raise ConfigError(f"eval.shard must be below eval.shards ({cfg.eval.shards}), got {cfg.eval.shard}")
