"""Job resources: the one schema that a profile's stages and slots and a spec's `resources` are
checked against (a typo such as `gpu: 4` is an error, not a silently dropped key), and the budget an
evaluation job needs, from its benchmark's episodes and step limits.
"""

from __future__ import annotations

import math
from typing import Any

from harness.errors import ThawError, did_you_mean

# key -> (kind, least value); "str" keys take any non-empty string
SCHEMA: dict[str, tuple[str, float | None]] = {
    "partition": ("str", None), "constraint": ("str", None), "gres": ("str", None), "account": ("str", None),
    "qos": ("str", None), "gpus": ("int", 0), "cpus": ("int", 1), "mem_gb": ("number", 0), "time_min": ("int", 1),
    "nodes": ("int", 1), "tasks_per_node": ("int", 1),
}
RESOURCE_KEYS = tuple(SCHEMA)


class ResourceError(ThawError):
    """A resource key or value is wrong; the message names where and what would be right."""


def check_resources(where: str, body: Any) -> dict[str, Any]:
    """`body` checked key by key; returns it as a plain dict."""
    if body is None:
        return {}
    if not isinstance(body, dict):
        raise ResourceError(f"{where} must be a mapping of resources ({', '.join(RESOURCE_KEYS)})")
    for key, value in body.items():
        if key not in SCHEMA:
            hint = did_you_mean(key, RESOURCE_KEYS, f"; valid: {', '.join(RESOURCE_KEYS)}")
            raise ResourceError(f"{where}: unknown resource '{key}'{hint}")
        kind, least = SCHEMA[key]
        if kind == "str":
            if not isinstance(value, str) or not value:
                raise ResourceError(f"{where}.{key} must be a non-empty string, got {value!r}")
            continue
        ok = not isinstance(value, bool) and (isinstance(value, int) if kind == "int" else
                                              isinstance(value, int | float) and math.isfinite(value))
        if not ok or value < least or (kind == "number" and value <= least):
            rule = f">= {least:g}" if kind == "int" else f"> {least:g}"
            raise ResourceError(f"{where}.{key} must be {'an integer' if kind == 'int' else 'a number'} {rule}, "
                                f"got {value!r}")
    return dict(body)


# Evaluation budget. Rendering dominates a rollout: about 5 control steps per second per CPU core with
# two cameras (docs: 10/s on 2 cores). The worst case is every episode running to its step limit.
STEPS_PER_CORE_S = 5.0
MARGIN = 1.25  # policy calls, environment resets and start-up on top of the steps
MEM_GB_PER_WORKER = 1.0  # one simulator process (MuJoCo + renderer) per core
POLICY_MEM_GB = 8.0  # the student's host copy, its processor and the episode buffers


def worst_case_steps(benchmark: str) -> int:
    """Control steps of one full evaluation if every episode runs to its limit."""
    if benchmark == "libero":
        from harness.benchmarks.libero import EPISODES_PER_TASK, SUITES

        return sum(s.n_tasks * s.max_steps * EPISODES_PER_TASK for s in SUITES.values())
    if benchmark == "robocasa-gr1":
        from harness.benchmarks.robocasa import EPISODES_PER_TASK, MAX_STEPS, TASKS

        return len(TASKS) * EPISODES_PER_TASK * MAX_STEPS
    raise ResourceError(f"no evaluation budget for benchmark '{benchmark}' (known: libero, robocasa-gr1)")


def registry_episodes_per_task(benchmark: str) -> int | None:
    """The episodes per task worst_case_steps plans for; None for a benchmark without a step budget."""
    if benchmark == "libero":
        from harness.benchmarks.libero import EPISODES_PER_TASK

        return EPISODES_PER_TASK
    if benchmark == "robocasa-gr1":
        from harness.benchmarks.robocasa import EPISODES_PER_TASK

        return EPISODES_PER_TASK
    return None


def eval_budget(benchmark: str, cpus: int) -> dict[str, int]:
    """The time (minutes) and memory (GB) one evaluation job with `cpus` cores needs."""
    seconds = worst_case_steps(benchmark) / (STEPS_PER_CORE_S * cpus) * MARGIN
    return {"time_min": math.ceil(seconds / 60), "mem_gb": math.ceil(POLICY_MEM_GB + MEM_GB_PER_WORKER * cpus)}
