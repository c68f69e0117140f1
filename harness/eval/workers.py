"""Environment worker processes and a policy that answers their requests in batches.

The evaluating process owns the policy (one copy, on its device); N spawned workers each own
their envs and pull (task, episode) items from a shared queue. A worker that needs a chunk puts
its request on one request queue and waits on its own reply queue; the evaluating process
takes every request already waiting (up to `max_batch`; and, if `max_wait_s` > 0, what arrives
that long after the first), runs one batched forward, and answers each. This is vla-eval's demand (env steps) / supply (policy
batches) split: with enough workers the policy's batch fills and it runs at its batched rate.

Each worker, and the policy here while they run, gets an equal share of the cores
(harness.sim.cpu_share): N workers never start N x cores renderer and BLAS threads.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
import traceback
from collections.abc import Callable

from harness.errors import ThawError
from harness.eval.executor import EpisodeExecutor, EpisodeSpec
from harness.sim import cpu_share


def _worker_main(wid: int, spec: EpisodeSpec, items, requests, reply, results, threads: int) -> None:
    cpu_share.limit_this_process(threads)
    executor = EpisodeExecutor(spec)

    def ask(request):
        requests.put((wid, request))
        answer = reply.get()
        if isinstance(answer, str):  # the policy failed; the evaluating process reports why
            raise RuntimeError(answer)
        return answer

    try:
        while True:
            item = items.get()
            if item is None:
                break
            row, frames = executor.run(item[0], item[1], ask)
            results.put(("episode", wid, item, row, frames))
    except BaseException:
        results.put(("error", wid, None, traceback.format_exc(), None))
    finally:
        try:
            executor.close()
        finally:
            results.put(("exit", wid, None, None, None))


def run_in_workers(spec: EpisodeSpec, items: list[tuple[str, int]], workers: int,
                   infer: Callable[[list[dict]], list] | None,
                   on_episode: Callable[[tuple[str, int], dict, list], None],
                   max_batch: int = 16, max_wait_s: float = 0.005, stats: dict | None = None) -> None:
    """Run `items` on `workers` spawned processes; `on_episode` is called here, in finish order."""
    if workers < 1:
        raise ValueError("run_in_workers needs workers >= 1")
    ctx = mp.get_context("spawn")  # fork would copy torch threads and GL state into children
    item_q, request_q, result_q = ctx.Queue(), ctx.Queue(), ctx.Queue()
    reply_qs = [ctx.Queue() for _ in range(workers)]
    for item in items:
        item_q.put(item)
    for _ in range(workers):
        item_q.put(None)
    # the policy's process is busy too: with one worker the two alternate, and a torch pool sized
    # to the machine spins on the core the worker is rendering on
    threads = cpu_share.threads_per_process(workers + 1)
    procs = [ctx.Process(target=_worker_main, args=(w, spec, item_q, request_q, reply_qs[w], result_q, threads),
                         daemon=True) for w in range(workers)]
    with cpu_share.children_threads(threads):
        for p in procs:
            p.start()
    policy_threads = cpu_share.limit_this_process(threads)  # the policy shares the cores with the workers
    batch_sizes: list[int] = []
    remaining, alive = len(items), set(range(workers))
    try:
        while remaining or alive:
            batch = []
            try:
                batch.append(request_q.get(timeout=0.02))
                deadline = time.perf_counter() + max_wait_s
                # no more requests can come than there are workers: do not wait for them. What is
                # already waiting joins at once; only then is there any waiting (max_wait_s), since a
                # worker blocked on its reply is a core doing nothing
                while len(batch) < min(max_batch, len(alive)):
                    try:
                        batch.append(request_q.get_nowait())
                        continue
                    except queue.Empty:
                        pass
                    left = deadline - time.perf_counter()
                    if left <= 0:
                        break
                    batch.append(request_q.get(timeout=left))
            except queue.Empty:
                pass
            if batch:
                if infer is None:
                    raise ThawError("a worker asked for actions but this evaluation has no policy to answer")
                try:
                    answers = infer([r for _, r in batch])
                except Exception as exc:
                    for wid, _ in batch:
                        reply_qs[wid].put(f"policy failed: {type(exc).__name__}: {exc}")
                    raise
                batch_sizes.append(len(batch))
                for (wid, _), answer in zip(batch, answers, strict=True):
                    reply_qs[wid].put(answer)
            while True:
                try:
                    kind, wid, item, payload, frames = result_q.get_nowait()
                except queue.Empty:
                    break
                if kind == "episode":
                    remaining -= 1
                    on_episode(item, payload, frames)
                elif kind == "error":
                    raise ThawError(f"env worker {wid} failed: {payload.strip().splitlines()[-1]}")
                else:
                    alive.discard(wid)
            dead = [w for w in alive if not procs[w].is_alive() and procs[w].exitcode not in (0, None)]
            if dead:
                raise ThawError(f"env worker {dead[0]} died (exit code {procs[dead[0]].exitcode})")
            if not alive and remaining:
                raise ThawError(f"all env workers exited with {remaining} episodes not run")
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=10)
        if policy_threads is not None:
            cpu_share.limit_this_process(policy_threads)
        if stats is not None:
            stats["batch_sizes"] = batch_sizes
            stats["threads_per_worker"] = threads

