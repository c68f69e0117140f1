"""The harness's own robosuite benchmark (`tabletop-mini`) and its scripted experts."""

from harness.sim.tasks import ACTION_DIM, CONTROL_HZ, STATE_DIM, SUITE, TASKS, VIEWS, get_task, resolve_tasks

__all__ = ["ACTION_DIM", "CONTROL_HZ", "STATE_DIM", "SUITE", "TASKS", "VIEWS", "get_task", "resolve_tasks"]
