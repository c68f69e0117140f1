"""Demo-collection worker processes that keep to the tasks whose envs they have built.

An env build costs about 2 CPU s and touches about 0.8 GB (MuJoCo compiling the robot and the
scene, the render context). From one shared job queue every worker is soon handed every task
and builds every task's env: at two workers on two cores, six builds for three tasks where one
worker makes three, and their page faults added 10-11 s of system time to a 55 s generation
(docs/benchmarks.md). Here the driver hands each free worker its next job itself
(`harness.sim.affinity.TaskAffinity`), and a worker keeps one env: it moves to another task only when none of its
own task's jobs is left, so it never needs the old env again.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Hashable, Iterator
from multiprocessing.connection import Connection, wait

from harness.errors import ThawError
from harness.sim import cpu_share
from harness.sim.affinity import TaskAffinity


def _worker_main(conn: Connection, run: Callable, threads: int) -> None:
    cpu_share.limit_this_process(threads)
    try:
        while (job := conn.recv()) is not None:
            conn.send(("done", run(job)))
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the driver is gone: nobody waits for results
        return
    except BaseException:
        conn.send(("error", traceback.format_exc()))


def run_jobs(jobs: list, workers: int, run: Callable, task_of: Callable[[object], Hashable],
             cost: dict) -> Iterator:
    """`run(job)` for every job on `workers` spawned processes; yields the results in finish order.
    `run` must be a module-level function (it is pickled by reference)."""
    ctx = mp.get_context("spawn")  # a forked MuJoCo/EGL context is not safe to reuse
    threads = cpu_share.threads_per_process(workers)
    plan = TaskAffinity(jobs, task_of, cost)
    conns: dict[int, Connection] = {}
    procs = []
    with cpu_share.children_threads(threads):
        for w in range(min(workers, len(jobs))):
            ours, theirs = ctx.Pipe()
            procs.append(ctx.Process(target=_worker_main, args=(theirs, run, threads), daemon=True))
            procs[-1].start()
            theirs.close()  # the worker holds it now: its exit reads as the end of this pipe
            conns[w] = ours
    finished = False
    try:
        running = {}
        for w, conn in conns.items():
            running[w] = job = plan.next(w)
            conn.send(job)
        while running:
            for conn in wait(list(conns.values())):
                w = next(k for k, c in conns.items() if c is conn)
                try:
                    kind, payload = conn.recv()
                except EOFError:
                    procs[w].join(timeout=10)
                    raise ThawError(f"data worker {w} died (exit code {procs[w].exitcode}) running a job of "
                                    f"{task_of(running[w])}") from None
                if kind == "error":
                    raise ThawError(f"data worker {w} failed: {payload.strip().splitlines()[-1]}")
                yield payload
                job = plan.next(w)
                conn.send(job)
                if job is None:
                    del running[w], conns[w]
                    conn.close()
                else:
                    running[w] = job
        finished = True
    finally:
        for p in procs:
            p.join(timeout=10 if finished else 0)  # done: each closes its env and exits on its own
            if p.is_alive():
                p.terminate()
                p.join(timeout=10)
        for conn in conns.values():
            conn.close()
