"""The physical limit of one simulator process: what one core does per second, part by part.

Benchmarks set a measured episodes/min beside the rate these parts allow (see
`harness.eval.timing`, `harness.data.timing`): physics-only control steps/s, camera renders/s
per view and the reset's cost, measured in a spawned process holding one core's share of
threads (harness.sim.cpu_share), i.e. what a worker of a fully subscribed machine gets.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
import time
from dataclasses import asdict, dataclass

from harness.sim import cpu_share


@dataclass(frozen=True)
class SimRates:
    task: str
    physics_steps_per_s: float  # control steps without rendering, the scripted expert acting
    renders_per_s: dict[str, float]  # one camera view drawn (and read back) at the camera size
    reset_s: float  # a seeded reset, including the first observation's renders
    # what a step that draws every view costs beyond one that draws none, timed through the env's own
    # step as an episode takes it (robosuite's camera observables, the flip to top-first rows): the
    # views' renders as an episode pays them, where `renders_per_s` times each camera's draw alone
    render_step_s: float = 0.0

    def work_seconds(self, resets: int, steps: int, renders_per_view: int) -> float:
        """One core's time for `resets` resets, `steps` control steps and `renders_per_view` renders
        of every view besides the resets' own."""
        draw = sum(renders_per_view / r for r in self.renders_per_s.values())
        return resets * self.reset_s + steps / self.physics_steps_per_s + draw


_WARM_STEPS = 3


def _measure(benchmark: str, task: str, image_size: int, views: tuple[str, ...], steps: int,
             renders: int, render_step: bool) -> dict:
    from harness.sim.registry import get_benchmark

    bench = get_benchmark(benchmark)
    env = bench.make_env(task, image_size=image_size, views=views)
    try:
        env.reset(0)  # the first render builds the GL context: untimed
        # so do the first steps: robosuite's controllers are numba functions, compiled on their first
        # call (about 10 s in a fresh install, before numba has cached them); counted, that one-time
        # cost made a 3 ms step read as 260 ms
        expert = bench.make_expert(task, env, 0)
        for _ in range(_WARM_STEPS):
            env.step(expert.act(env.raw_obs), render=False)
        resets, seed, done, physics = [], 0, 0, 0.0
        while done < steps:
            t0 = time.perf_counter()
            env.reset(seed)
            resets.append(time.perf_counter() - t0)
            expert = bench.make_expert(task, env, seed)
            while done < steps:
                action = expert.act(env.raw_obs)
                t0 = time.perf_counter()
                _, _, term, trunc, _ = env.step(action, render=False)
                physics += time.perf_counter() - t0
                done += 1
                if term or trunc:
                    break
            seed += 1
        # rendered and unrendered steps taking turns under the expert, so both see the same scenes
        drawn, plain, seed = [], [], seed + 1
        while render_step and len(drawn) < renders // 4:
            env.reset(seed)
            expert = bench.make_expert(task, env, seed)
            for k in range(2 * renders):
                action = expert.act(env.raw_obs)
                t0 = time.perf_counter()
                _, _, term, trunc, _ = env.step(action, render=k % 2 == 0)
                (plain if k % 2 else drawn).append(time.perf_counter() - t0)
                if term or trunc or len(drawn) >= renders // 4:
                    break
            seed += 1
        step_cost = max(0.0, statistics.median(drawn) - statistics.median(plain)) if render_step else 0.0
        sim, per_view = env.robosuite.sim, {}
        for view in env.views:
            camera = env.view_cameras[view]
            t0 = time.perf_counter()
            for _ in range(renders):
                sim.render(camera_name=camera, width=image_size, height=image_size, depth=False)[::-1].copy()
            per_view[view] = renders / (time.perf_counter() - t0)
    finally:
        env.close()
    return asdict(SimRates(task, done / physics, per_view, sorted(resets)[len(resets) // 2], step_cost))


def measure(benchmark: str, task: str, image_size: int, views: tuple[str, ...], steps: int = 200,
            renders: int = 100, render_step: bool = False) -> SimRates:
    """SimRates of `task`, measured in a fresh process limited to one thread per pool.
    `render_step`: also time rendered against unrendered steps (SimRates.render_step_s; the capacity
    plan's figure), which the other callers leave out of their time."""
    with cpu_share.children_threads(1):
        pool = mp.get_context("spawn").Pool(1, cpu_share.limit_this_process, (1,))
    with pool:
        rates = pool.apply(_measure, (benchmark, task, image_size, tuple(views), steps, renders, render_step))
    return SimRates(**rates)


def ideal_per_minute(core_seconds: float, workers: int, cores: int | None = None, policy_seconds: float = 0.0,
                     overlapped: bool = False, policy_wait_seconds: float | None = None) -> float:
    """Episodes/min when every busy core does nothing but its share of the episodes' work:
    `core_seconds` of env work and `policy_seconds` of policy work per episode, the latter at the
    largest batch the episodes in flight could form.

    Two bounds, the tighter wins. The cores': all the work over the cores that can be busy at
    once: the workers, and the policy's process beside them only when they do not wait for it
    (`overlapped`: each worker steps other episodes meanwhile, harness.eval.workers' slots). The
    workers': each worker's own chain of env work, plus, when it waits for its chunks, at least
    `policy_wait_seconds` per episode (its calls answered alone, at batch 1: a bigger batch
    would make it wait for other workers' requests; default `policy_seconds`)."""
    cores = cores or cpu_share.available_cores()
    busy_at_once = min(workers + (1 if overlapped else 0), cores)
    core_bound = (core_seconds + policy_seconds) / busy_at_once
    wait = 0.0 if overlapped else policy_seconds if policy_wait_seconds is None else policy_wait_seconds
    worker_bound = (core_seconds + wait) / workers
    return 60 / max(core_bound, worker_bound)
