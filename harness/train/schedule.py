"""Learning-rate schedule: linear warm-up, then cosine decay to a minimum over the full budget; and the
accumulation that makes the effective batch from the ranks' batches (torch-free, so a sweep's
pre-flight checks it for every job before any is submitted)."""

from __future__ import annotations

import math

from harness.errors import ConfigError


def accumulation_steps(cfg, world: int) -> int:
    """Micro-batches per optimizer step: train.batch_size = per_device_batch x world x accumulation."""
    per_step = cfg.train.per_device_batch * world
    if cfg.train.batch_size % per_step:
        raise ConfigError(
            f"train.batch_size ({cfg.train.batch_size}) must be a multiple of train.per_device_batch x world size "
            f"({cfg.train.per_device_batch} x {world})"
        )
    return cfg.train.batch_size // per_step


def lr_factor(step: int, total_steps: int, warmup_steps: int, min_ratio: float) -> float:
    """Multiplier of the base LR for optimizer step `step` (0-based).

    Warm-up ramps to 1 over `warmup_steps`; the cosine then reaches exactly `min_ratio` at the
    last step of the run (step total_steps - 1), as the paper's schedule decays over the full
    step budget rather than ending early.
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(total_steps - 1 - warmup_steps, 1)
    progress = min(max(step - warmup_steps, 0) / span, 1.0)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))
