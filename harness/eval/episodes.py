"""The (task, episode) list of an evaluation, its seeds, and its shards.

Initial states depend on (benchmark, task, episode) only, not on the evaluation seed: like
LIBERO's fixed init states, every seed and every checkpoint faces the same scenes, so their
differences are paired. The evaluation seed drives the policy's sampling (flow noise) and is
mixed into a per-episode policy seed.
"""

from __future__ import annotations

import hashlib

from harness.errors import ConfigError


def stable_seed(*parts: object) -> int:
    """A 31-bit seed from its parts, the same in every process and Python version (no hash())."""
    return int.from_bytes(hashlib.sha256("/".join(map(str, parts)).encode()).digest()[:4], "little") >> 1


def env_seed(benchmark: str, task: str, episode: int) -> int:
    return stable_seed("env", benchmark, task, episode)


def policy_seed(eval_seed: int, task: str, episode: int) -> int:
    return stable_seed("policy", eval_seed, task, episode)


def episode_list(tasks: list[str], episodes_per_task: int) -> list[tuple[str, int]]:
    """Task-major order: the canonical order of records and of shard slicing."""
    return [(task, ep) for task in tasks for ep in range(episodes_per_task)]


def shard_items(items: list[tuple[str, int]], shard: int, shards: int) -> list[tuple[str, int]]:
    """Round-robin slice: every shard gets a similar mix of tasks (so similar run time)."""
    if shards < 1 or not 0 <= shard < shards:
        raise ConfigError(f"eval.shard must be in [0, eval.shards) with eval.shards >= 1; got shard {shard} of {shards}")
    return items[shard::shards]
