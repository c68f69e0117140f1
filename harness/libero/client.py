"""LIBERO benchmark client: runs inside LIBERO's own environment and asks `thaw serve` for actions.

    python -m harness.libero.client --url ws://127.0.0.1:8000 --out results/eval \\
        --checkpoint-id ckpt-x --suites libero_spatial --tasks 0 --episodes 2

Needs only numpy, msgpack, websockets and pyyaml from the harness side (the project is installed
there with --no-deps by `thaw env libero`), plus hf-libero. Episode e of a task starts from
LIBERO's fixed init state e (mod their number), and its reset is seeded with e: the init state
sets the joints only, while the reset places the fixtures (their body positions) from numpy's
global RNG, so without the seed an episode's scene would depend on how many resets its env ran
before it (a shard or a resumed client starts a fresh env). So every checkpoint, seed, shard and
resume faces the same scenes (episode 0's is the one LIBERO's env gives after `seed(0)`); the
evaluation seed only drives the policy's sampling noise. The run folder is written
by harness.eval.records, as `thaw eval` writes its own: one line per finished episode, and the
same command run again after a kill resumes where it stopped.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

from harness.benchmarks import libero as registry
from harness.errors import ThawError
from harness.eval import benchmark_client as bench_client
from harness.eval import records
from harness.eval.episodes import stable_seed
from harness.eval.shards import shard_run_id
from harness.libero.setup import assets_problem


def _axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = quat_xyzw
    w = float(np.clip(w, -1.0, 1.0))
    s = np.sqrt(max(1.0 - w * w, 0.0))
    if s < 1e-8:
        return np.zeros(3, dtype=np.float32)
    return (np.array([x, y, z]) / s * 2.0 * np.arccos(w)).astype(np.float32)


def observation(obs: dict, instruction: str, views: tuple[str, ...]) -> dict:
    """LIBERO's raw observation -> what `thaw serve` takes (images top row first)."""
    state = np.concatenate([obs["robot0_eef_pos"], _axis_angle(obs["robot0_eef_quat"]), obs["robot0_gripper_qpos"]])
    images = {v: np.ascontiguousarray(obs[registry.VIEW_KEYS[v]][::-1, ::-1]) for v in views}
    return {"images": images, "state": state.astype(np.float32), "instruction": instruction}


def run_episode(env, policy, init_state, instruction: str, max_steps: int, views, replan: int, noise_seed: int,
                scene_seed: int) -> dict:
    t0 = time.perf_counter()
    env.seed(scene_seed)  # the fixtures' placement: a function of the episode, not of the env's history
    env.reset()
    obs = env.set_init_state(init_state)
    for _ in range(registry.SETTLE_STEPS):
        obs, _, _, _ = env.step(list(registry.NOOP_ACTION))
    success, steps, queue, calls = False, 0, [], 0
    digest = hashlib.sha256()  # of every executed action, as in-process rollouts record it
    while steps < max_steps and not success:
        if not queue:
            try:
                out = policy.infer(observation(obs, instruction, views), noise_seed=noise_seed + calls)
            except bench_client.EpisodeError as error:  # no outcome: the server failed, not the task
                return bench_client.failed_row(error, steps, calls, time.perf_counter() - t0, digest)
            queue, calls = list(out["actions"][:replan]), calls + 1
        action = np.ascontiguousarray(queue.pop(0), dtype=np.float64)
        digest.update(action.tobytes())
        obs, _, done, _ = env.step(action.tolist())
        steps += 1
        success = bool(done)
    return {"success": success, "steps": steps, "return": None, "wall_s": time.perf_counter() - t0,
            "queries": calls, "actions_sha": digest.hexdigest()[:16], "end_reason": "success" if success else "step_limit"}


def episode_plan(suites: list[registry.LiberoSuite], picked: list[str] | None, episodes: int):
    """(suite, task index, task name, episode) in run order; task names are unique across suites.

    `picked` entries are a task index or name, applied to every suite, or "suite/task" for one
    suite's task."""
    qualified = [p.split("/", 1) for p in picked or () if "/" in p]
    for suite_name, _ in qualified:
        if suite_name not in [s.name for s in suites]:
            registry.get_suite(suite_name)  # an unknown suite: its own message
            raise ThawError(f"--tasks names {suite_name}, which --suites leaves out")
    plan = []
    for suite in suites:
        mine = [t for s, t in qualified if s == suite.name] + [p for p in picked or () if "/" not in p]
        if picked and not mine:
            continue
        for t in dict.fromkeys(suite.task_index(p) for p in mine) if picked else range(suite.n_tasks):
            plan += [(suite, t, suite.tasks[t], e) for e in range(episodes)]
    return plan


def eval_spec(args: argparse.Namespace, plan) -> dict:
    """What fixes the outcomes, of the whole plan (every shard of it has the same), and which slice
    this client runs; a re-run into the same folder must match it (harness.eval.records)."""
    shard, shards = bench_client.shard(args)
    return {"checkpoint_id": args.checkpoint_id, "benchmark": registry.BENCHMARK,
            "tasks": sorted({f"{suite.name}/{name}" for suite, _, name, _ in plan}),
            "episodes_per_task": args.episodes, "replan_every": args.replan,
            "max_steps": {suite.name: suite.max_steps for suite, *_ in plan}, "image_size": args.image_size,
            "eval_seed": args.seed, "shards": shards, "shard": shard}


def evaluate(args: argparse.Namespace) -> str:

    bench_client.check_counts(args)
    picked = args.tasks.split(",") if args.tasks else None
    named = args.suites.split(",") if args.suites else []
    if not named and picked and all("/" in p for p in picked):  # "suite/task" entries name their suites
        named = list(dict.fromkeys(p.split("/", 1)[0] for p in picked))
    plan = episode_plan(registry.resolve_suites(named), picked, args.episodes)
    spec = eval_spec(args, plan)
    run_id = args.run_id or shard_run_id(records.run_id(spec, args.slot, "libero"), *bench_client.shard(args))
    plan = bench_client.take_shard(args, plan)
    out = Path(args.out)
    if bench_client.is_complete(args, run_id):
        return run_id
    problem = assets_problem()  # also writes LIBERO's config, so its import asks nothing
    if problem:
        raise ThawError(problem)
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import OffScreenRenderEnv

    with bench_client.ServedPolicy(args.url, args.timeout, args.reconnect_s) as policy:
        meta = policy.metadata
        views = tuple(v for v in meta.get("views", registry.VIEWS) if v in registry.VIEW_KEYS) or registry.VIEWS
        size = args.image_size or int(meta.get("image_size", 256))  # render at what the policy takes
        record, done = bench_client.open_run(args, run_id, registry.BENCHMARK, "harness.libero.client", meta, spec)
        bench, env, env_key = benchmark.get_benchmark_dict(), None, None
        try:
            for suite, t, name, e in plan:
                if (name, e) in done:
                    continue
                if env_key != (suite.name, t):
                    if env is not None:
                        env.close()
                    s = bench[suite.name]()
                    task = s.get_task(t)
                    if task.name != name:  # another LIBERO release: its numbers are not the paper's
                        raise ThawError(f"LIBERO's {suite.name} task {t} is '{task.name}', the registry says "
                                        f"'{name}': this LIBERO is not the release the protocol is defined on")
                    init_states = s.get_task_init_states(t)
                    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
                    env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=size, camera_widths=size)
                    env_key = (suite.name, t)
                row = run_episode(env, policy, init_states[e % len(init_states)], task.language, suite.max_steps,
                                  views, args.replan, stable_seed("policy", args.seed, name, e), scene_seed=e)
                records.append(out, run_id, {"task": name, "suite": suite.name, "episode": e, "seed": e, **row})
                print(f"{suite.name} task {t} episode {e}: {'success' if row['success'] else 'failure'} "
                      f"in {row['steps']} steps", flush=True)
        finally:
            if env is not None:
                env.close()
        records.finish(out, record, [(name, e) for _, _, name, e in plan])
    return run_id


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.libero.client", description=__doc__.split("\n")[0])
    bench_client.add_arguments(p, registry.EPISODES_PER_TASK, registry.REPLAN)
    p.add_argument("--suites", help=f"comma-separated (default: all of {', '.join(registry.SUITES)})")
    p.add_argument("--tasks", help="comma-separated task indices or names in each suite, or suite/task entries "
                                   "(default: all 10 of each suite)")
    p.add_argument("--image-size", type=int, default=None,
                   help="rendered camera size (default: the served policy's image size)")
    return bench_client.run_cli(evaluate, p, argv)


if __name__ == "__main__":
    sys.exit(main())
