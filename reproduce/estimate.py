"""How long a reproduction will take on this machine: unit costs measured here, times the work each stage does.

`calibrate` measures, in a few seconds, what one core of this machine does: a simulator step with
and without the cameras, a render of each view and a reset (harness.sim.limits, in a one-thread
process as a worker gets), a student training step and an action chunk, and a teacher training
step. `stage_seconds` multiplies them by the work the config asks of each stage, spread over the
processes that run at once. Failed episodes run to their step limit, so evaluation is counted as
if every episode failed (an upper bound) and demonstrations at the expert's typical length (half
the step limit: the tasks' limits are set at about twice the expert's mean length).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class UnitCosts:
    """Seconds of one core per unit of work, measured on this machine."""

    physics_step: float  # a control step, cameras not drawn
    render: float  # one frame of every view drawn
    reset: float
    env_build: float  # building one task's env (once per process and task)
    student_step: float  # one training step of the student at the preset's batch
    student_chunk: float  # one action chunk at batch 1 (a prefill and the flow steps)
    teacher_step: float  # one training step of a world-model teacher
    cores: int

    def as_json(self) -> dict:
        return asdict(self)


def _timed(fn, repeat: int) -> float:
    fn()  # the first call pays for allocation and kernel choice: untimed
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def _student_costs(cfg) -> tuple[float, float]:
    from harness.models.policy import QwenGR00T

    m, b = cfg.model, cfg.train.per_device_batch
    policy = QwenGR00T.build(m)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    rng = np.random.default_rng(0)
    views, size = len(m.views), m.image_size

    def images(n):
        return torch.from_numpy(rng.integers(0, 255, (n, views, size, size, 3), dtype=np.uint8))

    batch = {"images": images(b), "instruction": ["pick up the red cube"] * b,
             "state": torch.zeros(b, m.head.state_dim), "actions": torch.zeros(b, m.head.chunk, m.head.action_dim)}

    def step():
        loss = policy(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    one = images(1)
    chunk = _timed(lambda: policy.predict_action(one, ["pick up the red cube"], torch.zeros(1, m.head.state_dim)), 3)
    return _timed(step, 3), chunk


def _teacher_cost(cfg) -> float:
    from harness.teachers.world_model import FrameModel, WorldModelConfig

    wm = WorldModelConfig(views=tuple(cfg.model.views), image_size=cfg.model.image_size,
                          action_dim=cfg.model.head.action_dim, warp=cfg.reproduce.teacher_warp)
    model = FrameModel(wm)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    frames = torch.zeros(32, len(wm.views), wm.image_size, wm.image_size, 3, dtype=torch.uint8)
    actions = torch.zeros(32, wm.action_steps, wm.action_dim)

    def step():
        loss = model(frames, actions).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    return _timed(step, 3)


_MEASURED: dict[str, UnitCosts] = {}  # this process's measurements, by what they measured


def calibrate(cfg, task: str) -> UnitCosts:
    """Measure the unit costs on this machine (a few seconds); `task`: the simulated task timed. A
    process measures one config's costs once: a second reproduction in it (extended with more seeds,
    say) is on the same machine, and the measurement costs about as much as a small stage."""
    from harness.config import config_to_dict

    what = config_to_dict(cfg)
    what.pop("reproduce", None)  # the run around the students: of it, only the teacher's kind is timed
    key = json.dumps([what, task, cfg.reproduce.teacher_warp], sort_keys=True, default=str)
    if key not in _MEASURED:
        _MEASURED[key] = _calibrate(cfg, task)
    return _MEASURED[key]


def _calibrate(cfg, task: str) -> UnitCosts:
    from harness.sim import cpu_share, limits

    t0 = time.perf_counter()
    rates = limits.measure(cfg.data.benchmark, task, cfg.data.camera_size, tuple(cfg.model.views), steps=40,
                           renders=10)
    render = sum(1 / r for r in rates.renders_per_s.values())
    # the rest of that process's time: starting it, importing the simulator and building the env, which
    # every generation worker and evaluation job pays once per task
    build = max(time.perf_counter() - t0 - 2 * rates.reset_s - 40 / rates.physics_steps_per_s - 10 * render, 0.0)
    teacher = _teacher_cost(cfg)  # the teachers train here, in this process, with its threads
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # what a sweep job gets (one core each)
    try:
        student_step, chunk = _student_costs(cfg)
    finally:
        torch.set_num_threads(threads)
    return UnitCosts(physics_step=1 / rates.physics_steps_per_s, render=render, reset=rates.reset_s, env_build=build, student_step=student_step, student_chunk=chunk,
                     teacher_step=teacher, cores=cpu_share.available_cores())


def stage_seconds(cfg, costs: UnitCosts, tasks: tuple[str, ...], suite: tuple[str, ...], parallel: int,
                  arms: int = 3, workers: int = 2, held: dict[str, int] | None = None) -> dict[str, float]:
    """Estimated seconds of each stage; `tasks`: the evaluated tasks (the demonstrations'), `suite`:
    the corpus' tasks, `parallel`: sweep jobs at once (the local profile's max_parallel), `arms`: the
    students of each training seed (baseline, distilled-wm, distilled-control), `workers`: the
    simulator processes generating the data, `held`: the sweep's trainings ("train") and evaluations
    ("eval") already finished, which it reuses."""
    from harness.sim.registry import get_benchmark

    bench, r, c = get_benchmark(cfg.data.benchmark), cfg.reproduce, costs
    limits = bench.step_limits(tasks + tuple(t for t in suite if t not in tasks))
    workers = max(1, min(workers, c.cores))
    rendered = c.physics_step + c.render  # a step that records its frames

    def generation(names, episodes, steps_of) -> float:
        work = sum(episodes * (c.reset + steps_of(t) * rendered) for t in names) + len(names) * c.env_build
        return work / min(workers, len(names) * episodes)

    demos = generation(tasks, cfg.data.episodes_per_task, lambda t: limits[t] / 2)
    corpus = generation(suite, r.corpus_episodes_per_task, lambda t: min(limits[t], r.corpus_max_steps))
    teachers = 2 * r.teacher_steps * c.teacher_step
    jobs = max(1, min(parallel, c.cores))
    students = arms * len(r.train_seeds)

    def evaluation(runs: int) -> float:
        per_episode = 0.0
        for t in tasks:
            steps = min(limits[t], cfg.eval.max_steps or limits[t])
            observed = -(-steps // cfg.eval.replan_every)  # the policy sees (and the env renders) these steps
            per_episode += c.reset + steps * c.physics_step + observed * (c.render + c.student_chunk)
        return runs * cfg.eval.episodes_per_task * per_episode + runs * len(tasks) * c.env_build

    protocol = students * len(cfg.eval.seeds) * len(cfg.eval.device_slots)
    held = held or {}
    trained, evaluated = max(students - held.get("train", 0), 0), max(protocol - held.get("eval", 0), 0)
    sweep = (trained * cfg.train.steps * c.student_step + evaluation(evaluated)) / jobs
    perturbed = evaluation(students) if r.perturbation else 0.0
    # the probe: a student forward over at most ~2,000 corpus frames, in batches about the training batch
    corpus_frames = sum(r.corpus_episodes_per_task * min(limits[t], r.corpus_max_steps) for t in suite)
    analysis = min(corpus_frames, 2000) / max(cfg.train.per_device_batch, 1) * c.student_step
    return {"demos": demos, "corpus": corpus, "teachers": teachers, "sweep": sweep, "perturbed": perturbed,
            "analysis": analysis}
