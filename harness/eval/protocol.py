"""The evaluation protocol: every checkpoint is evaluated seeds x device slots times.

Paper, Sec. IV-A: two evaluation seeds crossed with two GPU types, mean and std over the four.
A device slot is a label ("a100", "rtx5090", "local-a"); what it maps to (a local device, a
SLURM partition) is the dispatcher's business, the slot is recorded with the result.
"""

from __future__ import annotations

from harness.config_schema import RunConfig
from harness.errors import ConfigError


def protocol_runs(cfg: RunConfig) -> list[tuple[int, str]]:
    """(eval_seed, device_slot) pairs, seed-major: [(s0, d0), (s0, d1), (s1, d0), (s1, d1)]."""
    seeds, slots = tuple(cfg.eval.seeds), tuple(cfg.eval.device_slots)
    if not seeds or not slots:
        raise ConfigError(f"eval.seeds ({list(seeds)}) and eval.device_slots ({list(slots)}) must both be non-empty")
    for name, values in (("eval.seeds", seeds), ("eval.device_slots", slots)):
        if len(set(values)) != len(values):
            raise ConfigError(f"{name} has a repeated entry: {list(values)}")
    return [(int(seed), str(slot)) for seed in seeds for slot in slots]
