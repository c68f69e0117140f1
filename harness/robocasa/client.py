"""RoboCasa-GR1 benchmark client: runs inside RoboCasa's own environment and asks `thaw serve` for actions.

    python -m harness.robocasa.client --url ws://127.0.0.1:8000 --out results/eval \\
        --checkpoint-id ckpt-x --tasks PnPCupToDrawerClose --episodes 2

It drives GR00T's gym wrapper of each environment (`gr1_unified/<task>_GR1ArmsAndWaistFourierHands_Env`):
the policy sees the 256x256 ego view, the 58-D sin-cos state and the task's instruction, and its
29-D action is split into the wrapper's five action parts. Episode e of a task resets with a
seed fixed by (task, e), so every checkpoint and evaluation seed faces the same scenes; the
evaluation seed drives only the policy's sampling noise. The run folder is written by
harness.eval.records, as `thaw eval` writes its own, and the same command run again after a
kill resumes where it stopped.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import sys
import time
from pathlib import Path

import numpy as np

from harness.benchmarks import robocasa as registry
from harness.data import state_layout
from harness.errors import ThawError
from harness.eval import benchmark_client as bench_client
from harness.eval import records
from harness.eval.episodes import episode_list, stable_seed
from harness.eval.shards import shard_run_id

ASSETS_HELP = ("RoboCasa-GR1's object and fixture meshes are not installed (they come from a hub, not with the "
               "package): run `python -m {package}.scripts.download_tabletop_assets -y` where it can reach the hub, "
               "or copy a downloaded `models/assets` tree to {where}")


def sin_cos_state(obs: dict) -> np.ndarray:
    """The 58-D state: for each part in ACTION_PARTS order, sin then cos of its joint positions
    (harness.data.state_layout, the transform the RoboCasa-GR1 presets train with)."""
    parts = []
    for name, n in registry.ACTION_PARTS:
        joints = np.asarray(obs[f"state.{name}"], dtype=np.float64).reshape(-1)
        if joints.size != n:
            raise ThawError(f"observation 'state.{name}' has {joints.size} values, the GR1 arms+waist layout has {n}")
        parts.append(joints)
    return state_layout.sin_cos(np.concatenate(parts)[None], [n for _, n in registry.ACTION_PARTS])[0]


def observation(obs: dict, video_key: str = registry.VIDEO_KEY) -> dict:
    """GR00T's RoboCasa observation -> what `thaw serve` takes."""
    instruction = obs.get(registry.INSTRUCTION_KEY, obs.get("annotation.human.action.task_description", ""))
    return {"images": {registry.VIEWS[0]: np.ascontiguousarray(obs[video_key])}, "state": sin_cos_state(obs),
            "instruction": str(instruction)}


def action_parts(action) -> dict[str, np.ndarray]:
    """A 29-D action -> the wrapper's {"action.left_arm": 7, ..., "action.waist": 3}."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.size != registry.ACTION_DIM:
        raise ThawError(f"the policy returned {a.size}-D actions; RoboCasa-GR1 takes {registry.ACTION_DIM}-D "
                        f"({', '.join(f'{n} {k}' for k, n in registry.ACTION_PARTS)})")
    out, i = {}, 0
    for name, n in registry.ACTION_PARTS:
        out[f"action.{name}"] = a[i:i + n]
        i += n
    return out


def assets_problem(package: str) -> str | None:
    """None when the package's downloaded assets are in place; else one line saying what to do."""
    root = Path(importlib.import_module(package).__file__).parent / "models" / "assets"
    objects = root / "objects"
    if not objects.is_dir() or not any(objects.iterdir()):
        return ASSETS_HELP.format(package=package, where=root)
    return None


def make_env(task: str, package: str):
    import gymnasium as gym

    importlib.import_module(f"{package}.utils.gym_utils.gymnasium_groot")  # registers the gr1_unified/* ids
    env_id = registry.env_id(task)
    if env_id not in gym.registry:
        raise ThawError(f"this {package} release does not define '{env_id}' (it defines "
                        f"{sum(k.startswith(registry.ENV_PREFIX) for k in gym.registry)} gr1_unified environments); "
                        "the paper's 24 need robocasa-gr1-tabletop-tasks with the Posttrain splits")
    try:
        return gym.make(env_id, enable_render=True)
    except (FileNotFoundError, ValueError) as e:  # MuJoCo names the first missing mesh
        if "No such file" in str(e) or "not found" in str(e):
            raise ThawError(f"{ASSETS_HELP.format(package=package, where='its models/assets')} ({e})") from None
        raise


def run_episode(env, policy, scene_seed: int, max_steps: int, replan: int, noise_seed: int, video_key: str) -> dict:
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=scene_seed)
    success, steps, queue, calls = False, 0, [], 0
    digest = hashlib.sha256()  # of every executed action, as in-process rollouts record it
    while steps < max_steps and not success:
        if not queue:
            try:
                out = policy.infer(observation(obs, video_key), noise_seed=noise_seed + calls)
            except bench_client.EpisodeError as error:  # no outcome: the server failed, not the task
                return bench_client.failed_row(error, steps, calls, time.perf_counter() - t0, digest)
            queue, calls = list(out["actions"][:replan]), calls + 1
        action = np.ascontiguousarray(queue.pop(0), dtype=np.float64)
        digest.update(action.tobytes())
        obs, _, terminated, truncated, info = env.step(action_parts(action))
        steps += 1
        success = bool(info.get("success", False))
        if terminated or truncated:
            break
    reason = "success" if success else ("failure" if terminated else "step_limit")
    return {"success": success, "steps": steps, "return": None, "wall_s": time.perf_counter() - t0,
            "queries": calls, "actions_sha": digest.hexdigest()[:16], "end_reason": reason}


def eval_spec(args: argparse.Namespace, tasks: list[str]) -> dict:
    """What fixes the outcomes, of every task (all shards have the same), and which slice this
    client runs; a re-run into the same folder must match it (harness.eval.records)."""
    shard, shards = bench_client.shard(args)
    return {"checkpoint_id": args.checkpoint_id, "benchmark": registry.BENCHMARK, "tasks": tasks,
            "episodes_per_task": args.episodes, "replan_every": args.replan, "max_steps": args.max_steps,
            "video_key": args.video_key, "eval_seed": args.seed, "shards": shards, "shard": shard}


def evaluate(args: argparse.Namespace) -> str:

    bench_client.check_counts(args)
    if args.max_steps < 1:
        raise ThawError("--max-steps must be >= 1")
    tasks = [registry.get_task(t) for t in args.tasks.split(",")] if args.tasks else list(registry.TASKS)
    spec = eval_spec(args, tasks)
    run_id = args.run_id or shard_run_id(records.run_id(spec, args.slot, "robocasa"), *bench_client.shard(args))
    items = bench_client.take_shard(args, episode_list(tasks, args.episodes))
    if bench_client.is_complete(args, run_id):
        return run_id
    registry.require()
    package = registry.package()
    problem = assets_problem(package)
    if problem:
        raise ThawError(problem)

    with bench_client.ServedPolicy(args.url, args.timeout, args.reconnect_s) as policy:
        record, done = bench_client.open_run(args, run_id, registry.BENCHMARK, "harness.robocasa.client",
                                             policy.metadata, spec, package=package)
        for task in tasks:
            todo = [e for t, e in items if t == task and (t, e) not in done]
            if not todo:
                continue
            env = make_env(task, package)
            try:
                for e in todo:
                    row = run_episode(env, policy, stable_seed("scene", task, e), args.max_steps,
                                      args.replan, stable_seed("policy", args.seed, task, e),
                                      args.video_key)
                    records.append(Path(args.out), run_id, {"task": task, "suite": registry.BENCHMARK, "episode": e,
                                                            "seed": e, **row})
                    print(f"{task} episode {e}: {'success' if row['success'] else 'failure'} in {row['steps']} steps",
                          flush=True)
            finally:
                env.close()
        records.finish(Path(args.out), record, items)
    return run_id


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.robocasa.client", description=__doc__.split("\n")[0])
    bench_client.add_arguments(p, registry.EPISODES_PER_TASK, registry.REPLAN)
    p.add_argument("--tasks", help=f"comma-separated task names (default: all {len(registry.TASKS)})")
    p.add_argument("--max-steps", type=int, default=registry.MAX_STEPS)
    p.add_argument("--video-key", default=registry.VIDEO_KEY, help="the wrapper's image the policy sees")
    return bench_client.run_cli(evaluate, p, argv)


if __name__ == "__main__":
    sys.exit(main())
