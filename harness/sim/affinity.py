"""Which (task, ...) job a free env process runs next, so that it keeps to the task whose env it built.

An env build costs seconds of CPU and touches hundreds of MB (MuJoCo compiling the robot and the
scene, the render context). Handed jobs from one shared queue in task order, every process soon
runs every task and builds every task's env; kept to its task, a process builds a new env only
when its own task has no job left (docs/benchmarks.md, data generation and evaluation).
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Hashable


class TaskAffinity:
    """Which job a free worker runs next: another of the task it ran last while one is left (its
    env is built); else one of the task with the fewest workers on it, the most work left first
    (`cost[task]` per job), so the run ends on the short tasks' jobs with every worker busy.

    `last` seeds the task a worker has an env for before its first job (its warm build)."""

    def __init__(self, jobs: list, task_of: Callable[[object], Hashable], cost: dict,
                 last: dict[Hashable, Hashable] | None = None):
        self.pending: dict[Hashable, collections.deque] = {}
        for job in jobs:
            self.pending.setdefault(task_of(job), collections.deque()).append(job)
        self.cost = cost
        self.last: dict[Hashable, Hashable] = {w: t for w, t in (last or {}).items() if t is not None}
        self.on: collections.Counter = collections.Counter(self.last.values())  # task -> workers on it

    def next(self, worker: Hashable):
        """The job `worker` runs now that it is free (None: nothing is left)."""
        task = self.last.pop(worker, None)
        if task is not None:
            self.on[task] -= 1
        if not self.pending.get(task):
            left = [t for t, jobs in self.pending.items() if jobs]
            if not left:
                return None
            task = min(left, key=lambda t: (self.on[t], -len(self.pending[t]) * self.cost[t]))
        self.on[task] += 1
        self.last[worker] = task
        return self.pending[task].popleft()
