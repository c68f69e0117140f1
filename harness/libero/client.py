"""LIBERO benchmark client: runs inside LIBERO's own environment and asks `thaw serve` for actions.

    python -m harness.libero.client --url ws://127.0.0.1:8000 --out results/eval \\
        --checkpoint-id ckpt-x --suites libero_spatial --tasks 0 --episodes 2

Needs only numpy, msgpack, websockets and pyyaml from the harness side (the project is installed
there with --no-deps by `thaw env libero`), plus hf-libero. Episode e of a task starts from
LIBERO's fixed init state e (mod their number), so every checkpoint and seed faces the same
scenes; the evaluation seed only drives the policy's sampling noise. One eval record per run,
one line per finished episode (a killed run keeps them), the same schema as `thaw eval`.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

from harness.libero import registry
from harness.libero.setup import assets_problem, ensure_libero_config


def _seed(*parts: object) -> int:
    return int.from_bytes(hashlib.sha256("/".join(map(str, parts)).encode()).digest()[:4], "little") >> 1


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


def run_episode(env, policy, init_state, instruction: str, max_steps: int, views, replan: int, noise_seed: int) -> dict:
    t0 = time.perf_counter()
    env.reset()
    obs = env.set_init_state(init_state)
    for _ in range(registry.SETTLE_STEPS):
        obs, _, _, _ = env.step(list(registry.NOOP_ACTION))
    success, steps, queue, calls = False, 0, [], 0
    while steps < max_steps and not success:
        if not queue:
            out = policy.infer(observation(obs, instruction, views), noise_seed=noise_seed + calls)
            queue, calls = list(out["actions"][:replan]), calls + 1
        obs, _, done, _ = env.step(np.asarray(queue.pop(0), dtype=np.float64).tolist())
        steps += 1
        success = bool(done)
    return {"success": success, "steps": steps, "return": None, "wall_s": time.perf_counter() - t0}


def evaluate(args: argparse.Namespace) -> str:
    from harness import results
    from harness.eval.client import PolicyClient

    ensure_libero_config()
    problem = assets_problem()
    if problem:
        raise SystemExit(problem)
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import OffScreenRenderEnv

    suites = registry.resolve_suites(args.suites.split(",") if args.suites else ())
    tasks = [int(t) for t in args.tasks.split(",")] if args.tasks else list(range(registry.TASKS_PER_SUITE))
    out = Path(args.out)
    run_id = args.run_id or results.new_run_id("eval")
    with PolicyClient(args.url) as policy:
        meta = policy.metadata
        views = tuple(v for v in meta.get("views", registry.VIEWS) if v in registry.VIEW_KEYS) or registry.VIEWS
        results.write_run(out, results.RunRecord(run_id, "eval", config=meta.get("config", {}),
                                                 tags={"benchmark": registry.BENCHMARK, **dict(args.tag)},
                                                 checkpoint={"id": args.checkpoint_id}))
        record = results.EvalRecord(run_id, args.checkpoint_id, registry.BENCHMARK, args.seed, args.slot,
                                    device={"client": "harness.libero.client", "mujoco_gl": os.environ.get("MUJOCO_GL")},
                                    episodes_per_task=args.episodes, complete=False)
        results.write_eval(out, record)
        bench = benchmark.get_benchmark_dict()
        for suite in suites:
            s = bench[suite.name]()
            for t in tasks:
                task = s.get_task(t)
                init_states = s.get_task_init_states(t)
                bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
                env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=args.image_size,
                                         camera_widths=args.image_size)
                env.seed(0)
                try:
                    for e in range(args.episodes):
                        row = run_episode(env, policy, init_states[e % len(init_states)], task.language,
                                          suite.max_steps, views, args.replan, _seed("policy", args.seed, task.name, e))
                        results.append_episodes(out, run_id, [{"task": task.name, "suite": suite.name, "episode": e,
                                                               "seed": e, **row}])
                        print(f"{suite.name} task {t} episode {e}: {'success' if row['success'] else 'failure'} "
                              f"in {row['steps']} steps", flush=True)
                finally:
                    env.close()
        results.write_eval(out, results.EvalRecord(**{**record.__dict__, "complete": True}))
    return run_id


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.libero.client", description=__doc__.split("\n")[0])
    p.add_argument("--url", default="ws://127.0.0.1:8000")
    p.add_argument("--out", required=True, help="results store root")
    p.add_argument("--checkpoint-id", required=True)
    p.add_argument("--suites", help=f"comma-separated (default: all of {', '.join(registry.SUITES)})")
    p.add_argument("--tasks", help="comma-separated task indices in each suite (default: all 10)")
    p.add_argument("--episodes", type=int, default=registry.EPISODES_PER_TASK)
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (policy sampling)")
    p.add_argument("--slot", default="local", help="device slot recorded with the run")
    p.add_argument("--replan", type=int, default=5, help="actions executed per policy call")
    p.add_argument("--image-size", type=int, default=256)
    p.add_argument("--run-id")
    p.add_argument("--tag", action="append", default=[], type=lambda s: tuple(s.split("=", 1)))
    args = p.parse_args(argv)
    print(evaluate(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
