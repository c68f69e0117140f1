"""Figures for the suite: expert success rates, env steps/s with cameras, demos/min per worker count
beside the physical limit (harness.sim.limits) of the same demonstrations."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from harness.data.collect import episode_seed, rollout
from harness.sim.registry import get_benchmark


def expert_success(tasks=(), episodes: int = 50, seed: int = 0, noise: float = 0.05, cameras: bool = False,
                   progress: bool = True, benchmark: str = "tabletop-mini") -> list[dict]:
    """Success of each expert on `episodes` seeded initial states (first attempts, no retries).
    Cameras do not change the physics, so they are off by default (6x faster)."""
    from tqdm import tqdm

    bench = get_benchmark(benchmark)
    rows = []
    for spec in bench.resolve_tasks(tasks):
        env = bench.make_env(spec.name, cameras=cameras)
        ok, lengths = 0, []
        for i in tqdm(range(episodes), desc=f"expert {spec.name}", disable=not progress, leave=False):
            success, _, steps = rollout(env, episode_seed(seed, spec.name, i), noise, record=False)
            ok += success
            lengths.append(steps)
        env.close()
        rows.append({"task": spec.name, "episodes": episodes, "successes": ok, "rate": ok / episodes,
                     "mean_steps": sum(lengths) / len(lengths), "max_steps": spec.max_steps})
    return rows


def env_steps_per_second(tasks=(), steps: int = 100, image_size: int = 64, benchmark: str = "tabletop-mini") -> list[dict]:
    """Control steps/s of each task with all its cameras rendering, the expert acting."""
    bench = get_benchmark(benchmark)
    make_expert = bench.make_expert
    rows = []
    for spec in bench.resolve_tasks(tasks):
        env = bench.make_env(spec.name, image_size=image_size)
        env.reset(0)
        env.step(env.robosuite.action_spec[0] * 0)  # first render builds the GL context: untimed
        done, start, seed = 0, time.perf_counter(), 0
        while done < steps:
            env.reset(seed)
            expert = make_expert(spec.name, env, seed)
            while done < steps:
                _, _, term, trunc, _ = env.step(expert.act(env.raw_obs))
                done += 1
                if term or trunc:
                    break
            seed += 1
        rows.append({"task": spec.name, "steps": done, "steps_per_s": done / (time.perf_counter() - start)})
        env.close()
    return rows


def demos_per_minute(cfg_spec, workers_list=(1, 2), progress: bool = True) -> list[dict]:
    """Time `thaw data generate` of the same small spec with each worker count (env start-up included)."""
    from harness.data.generate import generate
    from harness.sim.cpu_share import core_mark, idle_and_stolen_shares

    rows = []
    for workers in workers_list:
        tmp = Path(tempfile.mkdtemp(prefix="thaw-bench-"))
        try:
            start, mark = time.perf_counter(), core_mark()
            summary = generate(tmp / "ds", cfg_spec, workers=workers, progress=progress)
            total = time.perf_counter() - start
            # shares of all the machine's cores' time: left idle, and given to others by a hypervisor
            idle, stolen = idle_and_stolen_shares(mark, core_mark())
            rows.append({"workers": workers, "demos": summary["episodes"], "seconds": total,
                         "idle": idle, "stolen": stolen,
                         "collect_seconds": summary["seconds"], "demos_per_min": 60 * summary["episodes"] / total,
                         "frames_per_task": summary["frames_per_task"], "demos_per_task": summary["demos_per_task"]})
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return rows


def physical_limits(cfg_spec, rows: list[dict]) -> dict:
    """One core's rates for each task, and each run's ideal demos/min: its own demos' work (a
    reset, then physics and every view rendered at every recorded step) on min(workers, cores)
    cores. Expert retries and writing the demos are outside the limit."""
    from harness.sim import cpu_share, limits

    sims = {t: limits.measure(cfg_spec.benchmark, t, cfg_spec.camera_size, cfg_spec.views) for t in cfg_spec.tasks}
    cores = cpu_share.available_cores()
    for r in rows:
        # a recorded step renders every view (its frame), the reset renders the first
        work = sum(sims[t].work_seconds(r["demos_per_task"][t], r["frames_per_task"][t], r["frames_per_task"][t])
                   for t in cfg_spec.tasks)
        r["ideal_per_min"] = limits.ideal_per_minute(work / r["demos"], r["workers"], cores) if r["demos"] else 0.0
    return {"sims": sims, "cores": cores}


def format_demos(rows: list[dict], limit: dict | None = None) -> str:
    lines = []
    if limit:
        for sim in limit["sims"].values():
            renders = ", ".join(f"{v} {r:.0f}/s" for v, r in sim.renders_per_s.items())
            lines.append(f"one core, {sim.task}: physics-only {sim.physics_steps_per_s:.0f} steps/s | renders per view: "
                         f"{renders} | reset {1e3 * sim.reset_s:.0f} ms")
        lines.append(f"ideal = these rates on min(workers, {limit['cores']} cores), every recorded step rendering")
    base = rows[0]["demos_per_min"]
    for r in rows:
        line = (f"generate {r['demos']} demos with {r['workers']} worker(s): {r['seconds']:.1f} s, "
                f"{r['demos_per_min']:.1f} demos/min ({r['demos_per_min'] / base:.2f}x the first); cores idle "
                f"{r['idle']:.0%}, stolen {r['stolen']:.0%}")
        if limit and r["ideal_per_min"]:
            collecting = 60 * r["demos"] / r["collect_seconds"]
            line += (f" | ideal {r['ideal_per_min']:.1f} demos/min: {r['demos_per_min'] / r['ideal_per_min']:.0%} "
                     f"of it, {collecting / r['ideal_per_min']:.0%} while collecting (before packing the dataset)")
        lines.append(line)
    return "\n".join(lines)
