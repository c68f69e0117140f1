"""Every benchmark as one record: what a run on it needs, from the dataset to the paper's columns.

One `BenchmarkRecord` per benchmark says which views a policy sees and how they map onto the
benchmark's dataset cameras, the state/action layout, how many episodes a task is evaluated
with, the step limits and replan interval, how episode outcomes average into the paper's
columns, and where its rollouts run (in this process, or in a client in the benchmark's own
environment). Presets, sweep cells (`config_settings`), `thaw eval`, the clients, the analysis
and the table specs read it here instead of keeping their own copies.

Naming a benchmark (`data.benchmark=libero`, in a preset, a config file, an override or a sweep
spec) brings in its `config_settings()`; anything set in that same layer or a later one wins
(`harness.config.with_benchmark`). The defaults of `harness.config_schema` are tabletop-mini's setup.

Standard library only: the LIBERO and RoboCasa-GR1 clients import this inside their own
environments, where the harness's dependencies are absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from harness.benchmarks import libero, robocasa
from harness.errors import ThawError, did_you_mean


@dataclass(frozen=True)
class BenchmarkRecord:
    name: str
    views: tuple[str, ...]  # the policy's view names, in input order
    # view=dataset camera for the benchmark's usual dataset layout (empty: views are the camera names)
    camera_keys: tuple[str, ...]
    state_dim: int
    action_dim: int
    episodes_per_task: int  # the paper's evaluation budget
    replan_every: int  # actions executed per policy call
    max_steps: int | None  # control steps per episode; None: each task's (or suite's) own limit
    # how a run's episode outcomes become its score: the mean of per-suite rates over `columns`
    # (LIBERO's four-suite average), or the mean of per-task rates (RoboCasa-GR1's 24 envs)
    score: Literal["suite_mean", "task_mean"]
    columns: tuple[str, ...] = ()  # suites reported as table columns, in the paper's order
    # GR00T dataset layouts (meta/modality.json): named parts and the sin-cos state transform
    state_parts: tuple[str, ...] = ()
    action_parts: tuple[str, ...] = ()
    state_sin_cos: bool = False
    # where rollouts run: None in this process (harness.sim.registry), else the client module
    # run with `python -m` in the benchmark's own environment, made by `setup`'s DEFAULT_ENV
    client: str | None = None
    setup: str | None = None
    description: str = ""

    @property
    def external(self) -> bool:
        return self.client is not None

    def config_settings(self) -> dict[str, Any]:
        """The dotted config keys naming this benchmark sets (lists, as YAML would give them)."""
        return {
            # task names are the benchmark's own: a list naming another benchmark's tasks is dropped
            "data.tasks": [],
            "eval.tasks": [],
            "data.camera_keys": list(self.camera_keys),
            "data.state_parts": list(self.state_parts),
            "data.action_parts": list(self.action_parts),
            "data.state_sin_cos": self.state_sin_cos,
            "model.views": list(self.views),
            "model.head.state_dim": self.state_dim,
            "model.head.action_dim": self.action_dim,
            "eval.episodes_per_task": self.episodes_per_task,
            "eval.replan_every": self.replan_every,
            "eval.max_steps": self.max_steps,
        }


_GR1_PARTS = tuple(name for name, _ in robocasa.ACTION_PARTS)

RECORDS: dict[str, BenchmarkRecord] = {
    r.name: r
    for r in (
        # the harness's own robosuite suite (harness.sim.tasks); a task's step limit is its own
        BenchmarkRecord("tabletop-mini", views=("agentview", "wrist"), camera_keys=(), state_dim=9, action_dim=7,
                        episodes_per_task=10, replan_every=4, max_steps=None, score="task_mean",
                        description="robosuite Panda tabletop suite, two views (in-process)"),
        BenchmarkRecord("gr1-tabletop", views=("ego",), camera_keys=(), state_dim=36, action_dim=24,
                        episodes_per_task=10, replan_every=4, max_steps=None, score="task_mean",
                        description="robosuite GR1 humanoid pick/place, ego view (in-process)"),
        # Sec. IV: 4 suites x 10 tasks x 50 episodes, two views; StarVLA's LeRobot layout
        # (image, wrist_image); replan 5 and the per-suite step limits are openpi's/StarVLA's
        BenchmarkRecord("libero", views=libero.VIEWS, camera_keys=("agentview=image", "wrist=wrist_image"),
                        state_dim=libero.STATE_DIM, action_dim=libero.ACTION_DIM,
                        episodes_per_task=libero.EPISODES_PER_TASK, replan_every=libero.REPLAN, max_steps=None,
                        score="suite_mean", columns=tuple(libero.SUITES),
                        client="harness.libero.client", setup="harness.libero.setup",
                        description="LIBERO, 4 suites x 10 tasks, agentview + wrist (own environment)"),
        # Sec. IV: 24 envs x 20 episodes, one ego view, 29-D action, 58-D sin-cos state; GR00T layout
        BenchmarkRecord("robocasa-gr1", views=robocasa.VIEWS, camera_keys=("ego=ego_view",),
                        state_dim=robocasa.STATE_DIM, action_dim=robocasa.ACTION_DIM,
                        episodes_per_task=robocasa.EPISODES_PER_TASK, replan_every=robocasa.REPLAN,
                        max_steps=robocasa.MAX_STEPS, score="task_mean",
                        state_parts=_GR1_PARTS, action_parts=_GR1_PARTS, state_sin_cos=True,
                        client="harness.robocasa.client", setup="harness.robocasa.setup",
                        description="RoboCasa-GR1 tabletop, 24 envs, ego view (own environment)"),
    )
}


def get(name: str) -> BenchmarkRecord:
    if name not in RECORDS:
        hint = did_you_mean(name, RECORDS)
        raise ThawError(f"unknown benchmark '{name}'{hint}; valid: {', '.join(RECORDS)}")
    return RECORDS[name]
