"""How many threads each simulator process may use, so N processes never oversubscribe the cores.

Every library in a worker sizes its thread pool to the whole machine by default: torch, the
OpenMP/BLAS runtimes under numpy, and Mesa's llvmpipe rasterizer behind EGL/OSMesa. N workers
(plus the evaluating process that runs the policy) then run N x cores threads on `cores` cores,
and the context switches cost more than the threads gain at 64 px. Each process instead gets
`cores // processes` threads (at least one).

The pool sizes are read from the environment when each library loads, i.e. in the child, so
they are set in the parent's environment while the children are spawned (spawned children
inherit it) and restored afterwards.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator

# OpenMP (torch's intra-op pool, MKL), OpenBLAS, numexpr, Apple's Accelerate, Mesa llvmpipe
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "LP_NUM_THREADS")


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, which SLURM and taskset narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def idle_and_stolen_seconds() -> tuple[float, float]:
    """CPU seconds, summed over all of this machine's cores since boot, that the cores sat idle
    (waiting on I/O included) and that a hypervisor ran something else while they had work
    (Linux's steal time), from /proc/stat; (0.0, 0.0) where it is not reported. A process's own
    CPU time shows neither: only the wall clock shows a host that takes its cores away, and only
    the idle time shows cores a run could have used but left waiting."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return 0.0, 0.0
    if fields[:1] != ["cpu"] or len(fields) < 9:
        return 0.0, 0.0
    tick = os.sysconf("SC_CLK_TCK")
    return (int(fields[4]) + int(fields[5])) / tick, int(fields[8]) / tick


def core_mark() -> tuple[float, float, float]:
    """(wall-clock time, idle s, stolen s) now; two marks give a window's shares (`idle_and_stolen_shares`)."""
    return (time.time(), *idle_and_stolen_seconds())


def idle_and_stolen_shares(a: tuple, b: tuple) -> tuple[float, float]:
    """The shares of all the machine's cores' time between two marks that sat idle and that were stolen."""
    machine_s = (os.cpu_count() or 1) * max(1e-9, b[0] - a[0])
    return max(0.0, b[1] - a[1]) / machine_s, max(0.0, b[2] - a[2]) / machine_s


def threads_per_process(processes: int, cores: int | None = None) -> int:
    """Each of `processes` busy processes gets an equal share of the cores, at least one thread."""
    return max(1, (cores or available_cores()) // max(1, processes))


# How much nicer than the evaluating process an env worker runs when there are not cores enough for
# all: Linux's scheduler weighs nice 5 at 335 against nice 0's 1024, so two busy workers weigh less
# together than the policy's process and it keeps a core to itself whenever it has work
WORKER_NICENESS = 5


def worker_niceness(workers: int, cores: int | None = None) -> int:
    """The niceness increment of each of `workers` env workers beside the policy's process.

    0 while each process has a core of its own. With fewer cores, every worker waits on the policy's
    process (its imports and load at start-up, its forwards in the run), and it waited while sharing
    a core with workers: at start-up the workers built their envs first and then sat idle while it
    finished loading alone (7-11% of the cores' time idle before the first request, 0-1% with the
    workers nicer; docs/benchmarks.md). The workers then share what it leaves."""
    return WORKER_NICENESS if workers + 1 > (cores or available_cores()) else 0


def thread_env(threads: int) -> dict[str, str]:
    # llvmpipe's LP_NUM_THREADS counts rasterizer threads besides the calling one; 0 rasterizes
    # in the calling thread, which at one thread is the same work without the hand-offs
    return {name: str(threads if name != "LP_NUM_THREADS" else (0 if threads == 1 else threads))
            for name in THREAD_VARS}


@contextlib.contextmanager
def children_threads(threads: int) -> Iterator[None]:
    """Processes spawned inside this block start with `threads` threads per pool."""
    saved = {name: os.environ.get(name) for name in THREAD_VARS}
    os.environ.update(thread_env(threads))
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def limit_this_process(threads: int) -> int | None:
    """Bound the pools of a process that has already started: torch's, when it is loaded.
    -> the size it had (to restore), None without torch."""
    if "torch" not in sys.modules:
        return None
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    return before
