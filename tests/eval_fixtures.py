"""Tiny policy folders and eval configs the evaluation tests build themselves."""

import dataclasses

import torch

from harness.config import load_config
from harness.eval.normalization import write_normalization
from harness.models.policy import QwenGR00T

STATE_STATS = {"mean": [0.0] * 9, "std": [0.5] * 9, "min": [-1.0] * 9, "max": [1.0] * 9,
               "q01": [-1.0] * 9, "q99": [1.0] * 9}
ACTION_STATS = {"mean": [0.0] * 7, "std": [1.0] * 7, "min": [-0.5] * 7, "max": [0.7] * 7,
                "q01": [-0.5] * 7, "q99": [0.7] * 7}


def save_tiny_policy(folder, overrides=(), seed=0, normalization=True):
    cfg = load_config("tiny", overrides=["align.weight=0", *overrides])
    torch.manual_seed(seed)
    QwenGR00T.build(cfg.model, cfg.align).save_pretrained(folder)
    if normalization:
        a = cfg.model.head.action_dim
        stats = {k: (v[:1] * a) for k, v in ACTION_STATS.items()}
        write_normalization(folder, {"mode": "mean_std", "stats": STATE_STATS}, {"mode": "min_max", "stats": stats})
    return cfg


def eval_cfg(cfg=None, **eval_fields):
    cfg = cfg or load_config("tiny", overrides=["align.weight=0"])
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, **eval_fields))


def strip_time(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
