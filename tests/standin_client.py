"""A stand-in LIBERO client: the real client's arguments, plan, spec, shard slice and run folder,
the real wire protocol to a real `thaw serve`, and a small deterministic point-mass world in
place of LIBERO's simulator (which needs its own environment and 3D assets).

    python standin_client.py --url ws://... --out STORE --checkpoint-id X --suites libero_spatial \\
        --tasks 0,1 --episodes 2 --shard 1/2

Each episode runs `--steps` control steps from a start fixed by (task, episode); the policy sees
rendered-looking images and the state, and its actions move the point. An episode succeeds when
the point ends closer to the origin than it started, so outcomes depend on every action served.
With THAW_STANDIN_DIE_AFTER=N the client SIGKILLs itself after finishing N episodes: a shard
killed mid-run, for the resume tests. With THAW_STANDIN_BAD_EPISODES=2,5 episodes 2 and 5 of each task
send an observation the server refuses (an error reply); with THAW_STANDIN_STEP_S=S each control
step takes S seconds more (time for a test to kill the server mid-run).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from harness.benchmarks import libero as registry
from harness.eval import benchmark_client as bench_client
from harness.eval import records
from harness.eval.episodes import stable_seed
from harness.eval.shards import shard_run_id
from harness.libero.client import episode_plan, eval_spec


def run_episode(policy, task: str, episode: int, steps: int, replan: int, noise_seed: int, meta: dict) -> dict:
    t0 = time.perf_counter()
    step_s = float(os.environ.get("THAW_STANDIN_STEP_S", "0"))
    bad = {int(e) for e in os.environ.get("THAW_STANDIN_BAD_EPISODES", "").split(",") if e}
    rng = np.random.default_rng(stable_seed("standin-scene", task, episode))
    size, views = int(meta["image_size"]), list(meta["views"])
    point = rng.uniform(-1, 1, registry.STATE_DIM).astype(np.float32)
    start, queue, calls = float(np.linalg.norm(point)), [], 0
    digest = hashlib.sha256()
    for step in range(steps):
        if not queue:
            shade = np.uint8(int(128 + 100 * np.tanh(point[0])))
            images = {v: np.full((size, size, 3), shade, np.uint8) for v in views}
            images[views[0]][step % size] = rng.integers(0, 256, (size, 3), dtype=np.uint8)
            # a state of the wrong width: the server refuses it with an error reply, mid-run
            state = point[:-1] if episode in bad else point
            try:
                out = policy.infer({"images": images, "state": state, "instruction": task.replace("_", " ")},
                                   noise_seed=noise_seed + calls)
            except bench_client.EpisodeError as error:  # no outcome: the server failed, not the task
                return bench_client.failed_row(error, step, calls, time.perf_counter() - t0, digest)
            queue, calls = list(out["actions"][:replan]), calls + 1
        action = np.ascontiguousarray(queue.pop(0), dtype=np.float64)
        digest.update(action.tobytes())
        time.sleep(step_s)
        point[:registry.ACTION_DIM] -= 0.05 * action.astype(np.float32) * np.sign(point[:registry.ACTION_DIM])
    return {"success": bool(np.linalg.norm(point) < start), "steps": steps, "return": None,
            "wall_s": time.perf_counter() - t0, "queries": calls, "actions_sha": digest.hexdigest()[:16]}


def evaluate(args: argparse.Namespace) -> str:
    bench_client.check_counts(args)
    picked = args.tasks.split(",") if args.tasks else None
    plan = episode_plan(registry.resolve_suites(args.suites.split(",") if args.suites else []), picked, args.episodes)
    spec = eval_spec(args, plan)
    run_id = args.run_id or shard_run_id(records.run_id(spec, args.slot, "standin"), *bench_client.shard(args))
    plan = bench_client.take_shard(args, plan)
    if bench_client.is_complete(args, run_id):
        return run_id
    die_after = int(os.environ.get("THAW_STANDIN_DIE_AFTER", "0"))
    with bench_client.ServedPolicy(args.url, args.timeout, args.reconnect_s) as policy:
        record, done = bench_client.open_run(args, run_id, registry.BENCHMARK, "standin_client", policy.metadata, spec)
        finished = 0
        for suite, t, name, e in plan:
            if (name, e) in done:
                continue
            row = run_episode(policy, name, e, args.steps, args.replan, stable_seed("policy", args.seed, name, e),
                              policy.metadata)
            records.append(Path(args.out), run_id, {"task": name, "suite": suite.name, "episode": e, "seed": e, **row})
            print(f"{suite.name} task {t} episode {e}: {'success' if row['success'] else 'failure'}", flush=True)
            finished += 1
            if finished == die_after:
                os.kill(os.getpid(), signal.SIGKILL)
        records.finish(Path(args.out), record, [(name, e) for _, _, name, e in plan])
    return run_id


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="standin_client.py", description=__doc__.split("\n")[0])
    bench_client.add_arguments(p, registry.EPISODES_PER_TASK, registry.REPLAN)
    p.add_argument("--suites")
    p.add_argument("--tasks")
    p.add_argument("--image-size", type=int, default=None)
    p.add_argument("--steps", type=int, default=int(os.environ.get("THAW_STANDIN_STEPS", "12")))
    return bench_client.run_cli(evaluate, p, argv)


if __name__ == "__main__":
    sys.exit(main())
