"""Tiny policy folders and eval configs the evaluation tests build themselves."""

import dataclasses

import torch

from harness.config import load_config
from harness.models.normalization import write_normalization
from harness.models.policy import QwenGR00T

# per-dimension statistics, repeated to the policy's state and action sizes
STATE_STATS = {"mean": 0.0, "std": 0.5, "min": -1.0, "max": 1.0, "q01": -1.0, "q99": 1.0}
ACTION_STATS = {"mean": 0.0, "std": 1.0, "min": -0.5, "max": 0.7, "q01": -0.5, "q99": 0.7}


def save_tiny_policy(folder, overrides=(), seed=0, normalization=True, preset="tiny"):
    cfg = load_config(preset, overrides=["align.weight=0", *overrides])
    torch.manual_seed(seed)
    QwenGR00T.build(cfg.model, cfg.align).save_pretrained(folder)
    if normalization:
        s, a = cfg.model.head.state_dim, cfg.model.head.action_dim
        write_normalization(folder, {"mode": "mean_std", "stats": {k: [v] * s for k, v in STATE_STATS.items()}},
                            {"mode": "min_max", "stats": {k: [v] * a for k, v in ACTION_STATS.items()}})
    return cfg


def eval_cfg(cfg=None, **eval_fields):
    cfg = cfg or load_config("tiny", overrides=["align.weight=0"])
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, **eval_fields))


def strip_time(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
