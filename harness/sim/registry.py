"""Which in-process simulated benchmarks exist, and the few things every consumer needs of one.

Data generation, expert checks and evaluation look a benchmark up here by its name
(`data.benchmark`) instead of importing one suite's modules, so a new suite is one entry.
Suites are imported lazily: naming one must not import robosuite.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import cached_property
from types import ModuleType

from harness.errors import ThawError, did_you_mean


@dataclass(frozen=True)
class Benchmark:
    name: str
    suite_module: str  # TASKS, VIEWS, STATE_NAMES, ACTION_NAMES, CONTROL_HZ, resolve_tasks, check_views
    env_class: str  # "module:Class" with reset(seed)/step/close
    expert_module: str  # make_expert(task, env, seed, noise)
    robot_type: str  # LeRobot info.json robot_type

    @cached_property
    def suite(self) -> ModuleType:
        return importlib.import_module(self.suite_module)

    @property
    def tasks(self) -> dict:
        return self.suite.TASKS

    @property
    def views(self) -> tuple[str, ...]:
        return self.suite.VIEWS

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.suite.STATE_NAMES

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.suite.ACTION_NAMES

    @property
    def control_hz(self) -> int:
        return self.suite.CONTROL_HZ

    def resolve_tasks(self, names=()) -> list:
        return self.suite.resolve_tasks(tuple(names))

    def step_limits(self, names=(), cap: int | None = None) -> dict[str, int]:
        """Each named task's step limit (under `cap` if given): what one episode costs at most."""
        return {t.name: min(t.max_steps, cap or t.max_steps) for t in self.resolve_tasks(names)}

    def check_views(self, views) -> None:
        self.suite.check_views(tuple(views))

    def make_env(self, task: str, **kwargs):
        module, cls = self.env_class.split(":")
        env = getattr(importlib.import_module(module), cls)(task, **kwargs)
        env.benchmark = self.name  # lets rollouts find the expert of the env they are given
        return env

    def make_expert(self, task: str, env, seed: int, noise: float = 0.05):
        return importlib.import_module(self.expert_module).make_expert(task, env, seed, noise)


BENCHMARKS: dict[str, Benchmark] = {
    b.name: b
    for b in (
        Benchmark("tabletop-mini", "harness.sim.tasks", "harness.sim.env:TabletopEnv", "harness.sim.experts", "panda"),
        Benchmark("gr1-tabletop", "harness.sim.gr1", "harness.sim.gr1:GR1Env", "harness.sim.gr1_experts", "gr1"),
    )
}


def get_benchmark(name: str) -> Benchmark:
    if name not in BENCHMARKS:
        hint = did_you_mean(name, BENCHMARKS)
        raise ThawError(f"unknown simulated benchmark '{name}'{hint}; valid: {', '.join(BENCHMARKS)} "
                        "(libero and robocasa-gr1 run in their own client against `thaw serve`)")
    return BENCHMARKS[name]


def benchmark_of(env) -> Benchmark:
    """The benchmark an env belongs to (envs built directly, not through make_env, are tabletop-mini)."""
    return get_benchmark(getattr(env, "benchmark", "tabletop-mini"))
