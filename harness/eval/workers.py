"""Environment worker processes and a policy that answers their requests in batches.

The evaluating process owns the policy (one copy, on its device); N spawned workers each own
their envs and pull (task, episode) items from a shared queue. A worker that needs a chunk sends
its request on its own pipe to the evaluating process and waits for the answer on the same pipe;
the evaluating process takes every request already waiting (up to `max_batch`), gathers more
while that idles no core (`EnvWorkerPool._next_batch`), runs one batched forward, and answers
each. This is vla-eval's demand (env steps) / supply (policy batches) split: with enough workers
the policy's batch fills and it runs at its batched rate.

Each worker keeps `slots` episodes in flight, each in its own envs (double buffering, as in
Sample Factory): when one episode's request goes out the worker steps another instead of waiting,
so its core does not idle while the policy computes, and the requests of all slots wait together
to be batched. Episodes are generators (harness.eval.executor), so this is one thread, one
render context per env, no locking.

Requests and answers go over pipes written by the thread that sends them, not over
`multiprocessing.Queue`s: a queue hands each message to a feeder thread, which must wake and win
the interpreter lock from a thread that is stepping physics or computing a forward before the
bytes leave. Those hand-offs, two per request, left the cores idle 9-11% of the time at 2 workers
on 2 cores (3-6% with pipes) and made the same episodes take 6% longer (docs/benchmarks.md). A
request larger than the pipe's buffer (a socket's, 208 KiB by default on Linux: two 224 px views
are 294 KiB) makes its worker wait until the evaluating process reads it.

The pool starts before the policy loads (`EnvWorkerPool`, then `run`): each worker builds the env
of the task it will most likely run first while the evaluating process imports and loads the
policy, so a worker's start-up (interpreter, robosuite, the scene's compile and render context:
seconds on a CPU) is not added to the policy's.

Each worker, and the policy here while they run, gets an equal share of the cores
(harness.sim.cpu_share): N workers never start N x cores renderer and BLAS threads.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import queue
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection, wait

from harness.errors import ThawError
from harness.eval.executor import EpisodeExecutor, EpisodeSpec
from harness.sim import cpu_share


def _worker_main(wid: int, spec: EpisodeSpec, slots: int, warm_task: str | None, items, policy: Connection,
                 results, threads: int) -> None:
    cpu_share.limit_this_process(threads)
    # one executor per slot: its own envs, so the episodes in flight never share a simulator
    executors = [EpisodeExecutor(spec) for _ in range(slots if spec.kind == "model" else 1)]
    active: dict[int, tuple] = {}  # slot -> (item, its episode generator)
    span = [None, None]  # wall-clock times its first episode started and its last one ended

    def start(slot: int) -> bool:
        """Begin the next item in `slot` (-> False once the items are exhausted). A scripted
        episode never asks for anything and runs to its end here."""
        while (item := items.get()) is not None:
            span[0] = span[0] or time.time()
            steps = executors[slot].episode(item[0], item[1])
            try:
                policy.send(((wid, slot, len(active) + 1), next(steps)))
                active[slot] = (item, steps)
                return True
            except StopIteration as done:
                results.put(("episode", wid, item, *done.value))
        return False

    try:
        if warm_task is not None:
            executors[0].env(warm_task)
        results.put(("ready", wid, None, time.time(), None))
        if warm_task is not None:  # the other slots' envs, while the policy is still loading
            for executor in executors[1:]:
                executor.env(warm_task)
        more = True
        for slot in range(len(executors)):
            more = more and start(slot)
        while active:
            slot, answer = policy.recv()
            if isinstance(answer, str):  # the policy failed; the evaluating process reports why
                raise RuntimeError(answer)
            item, steps = active[slot]
            try:
                policy.send(((wid, slot, len(active)), steps.send(answer)))
            except StopIteration as done:
                del active[slot]
                results.put(("episode", wid, item, *done.value))
                more = more and start(slot)
                if slot not in active and active:  # one episode fewer in flight: the batcher must know
                    policy.send(((wid, None, len(active)), None))
        span[1] = time.time()
    except BaseException:
        results.put(("error", wid, None, traceback.format_exc(), None))
    finally:
        cpu_s = sum(executor.cpu_s() for executor in executors)
        try:
            for executor in executors:
                executor.close()
        finally:
            results.put(("exit", wid, None, span, cpu_s))


class EnvWorkerPool:
    """`workers` spawned env processes, started at once; `run` gives them their items.

    `warm_tasks[w]` (if given) is the task worker w builds its env for as soon as it starts, before
    any item arrives: the evaluating process can load its policy meanwhile."""

    def __init__(self, spec: EpisodeSpec, workers: int, warm_tasks: list[str] | None = None, slots: int = 1):
        if workers < 1 or slots < 1:
            raise ValueError("EnvWorkerPool needs workers >= 1 and slots >= 1")
        ctx = mp.get_context("spawn")  # fork would copy torch threads and GL state into children
        self.workers = workers
        self.slots = slots if spec.kind == "model" else 1  # scripted episodes never wait on anything
        self.item_q, self.result_q = ctx.Queue(), ctx.Queue()
        pipes = [ctx.Pipe() for _ in range(workers)]  # (this end, the worker's end), one per worker
        self.policy_conns = {w: ours for w, (ours, _) in enumerate(pipes)}  # those still open
        self.requests: collections.deque = collections.deque()  # received, not yet in a batch
        # the policy's process is busy too: with one worker the two alternate, and a torch pool sized
        # to the machine spins on the core the worker is rendering on
        self.threads = cpu_share.threads_per_process(workers + 1)
        warm = list(warm_tasks or [])
        self.started = time.time()
        self.ready_s: dict[int, float] = {}  # worker -> seconds from the pool's start to its env built
        self.spans: dict[int, tuple] = {}  # worker -> its first episode's start, last one's end (pool seconds)
        self.env_cpu_s: dict[int, float] = {}  # worker -> its envs' CPU seconds (EpisodeExecutor.cpu_s)
        self.procs = [ctx.Process(target=_worker_main, daemon=True,
                                  args=(w, spec, self.slots, warm[w] if w < len(warm) else None, self.item_q, pipes[w][1],
                                        self.result_q, self.threads))
                      for w in range(workers)]
        with cpu_share.children_threads(self.threads):
            for p in self.procs:
                p.start()
        for _, theirs in pipes:  # the workers hold them now: a worker's exit then reads as the end of its pipe
            theirs.close()

    def close(self) -> None:
        for p in self.procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=10)
        for conn in self.policy_conns.values():
            conn.close()
        self.policy_conns = {}

    def run(self, items: list[tuple[str, int]], infer: Callable[[list[dict]], list] | None,
            on_episode: Callable[[tuple[str, int], dict, list], None], max_batch: int = 16,
            max_wait_s: float = 0.0, stats: dict | None = None) -> None:
        """Run `items` on the workers; `on_episode` is called here, in finish order. Once per pool."""
        for item in items:
            self.item_q.put(item)
        for _ in range(self.workers):
            self.item_q.put(None)
        policy_threads = cpu_share.limit_this_process(self.threads)  # the policy shares the cores with the workers
        batch_sizes: list[int] = []
        remaining, alive = len(items), set(range(self.workers))
        self.cores = cpu_share.available_cores()
        self.batch_timeouts = 0  # gathering batches that went after a second without requests
        self.in_flight = dict.fromkeys(range(self.workers), self.slots)
        # the machine's idle and stolen core-seconds when the first request came and when the last
        # episode ended: the benchmark tells from them how busy the cores were in start-up and in episodes
        self.core_marks: dict[str, tuple[float, float, float]] = {}
        try:
            while remaining or alive:
                batch = self._next_batch(max_batch, len(alive), max_wait_s)
                if batch:
                    self._answer(batch, infer)
                    batch_sizes.append(len(batch))
                remaining -= self._collect(alive, on_episode)
                dead = [w for w in alive if not self.procs[w].is_alive() and self.procs[w].exitcode not in (0, None)]
                if dead:
                    raise ThawError(f"env worker {dead[0]} died (exit code {self.procs[dead[0]].exitcode})")
                if not alive and remaining:
                    raise ThawError(f"all env workers exited with {remaining} episodes not run")
        finally:
            if policy_threads is not None:
                cpu_share.limit_this_process(policy_threads)
            if stats is not None:
                stats["batch_sizes"] = batch_sizes
                stats["batch_timeouts"] = self.batch_timeouts
                stats["threads_per_worker"] = self.threads
                stats["worker_ready_s"] = [self.ready_s[w] for w in sorted(self.ready_s)]
                spans = [self.spans[w] for w in sorted(self.spans)]
                # each worker's seconds from its first episode's start to its last one's end
                stats["worker_busy_s"] = [b - a for a, b in spans]
                stats["worker_span_s"] = spans
                stats["env_slots"] = self.slots
                stats["env_cpu_s"] = sum(self.env_cpu_s.values())
                stats["pool_started"] = self.started
                stats["core_marks"] = self.core_marks

    def _next_batch(self, max_batch: int, alive: int, max_wait_s: float) -> list:
        """The requests to answer in one forward ([] if none came for 20 ms: the caller collects
        results meanwhile). No more can come than there are episodes in flight.

        What is already waiting joins at once. Beyond that, waiting is a trade: a worker blocked on
        its reply is a core doing nothing, but a bigger batch costs less per request. By default
        (`max_wait_s` 0) the batch goes at once when a core is spare for the policy or a worker has
        no other episode to step; when every core has a worker stepping on it (and workers keep
        several episodes in flight), it gathers until one worker has all its episodes waiting: that
        worker's core then runs the forward, and the others' requests share it. `max_wait_s` > 0
        instead waits that long after the first request, whatever the workers do."""
        batch: list = []
        held: dict[int, int] = {}  # worker -> its requests in this batch
        limit = min(max_batch, alive * self.slots)
        # a core to spare for the policy (fewer workers than cores, or some have finished): answer at once
        gather = self.slots > 1 and not max_wait_s and alive + 1 > self.cores
        deadline = 0.0  # with max_wait_s: that long after the first request
        while len(batch) < limit:
            if not self.requests:
                if batch and not max_wait_s and (not gather or any(n >= self.in_flight[w] for w, n in held.items())):
                    if not self._receive(0.0):  # only what is already waiting
                        break
                    continue
                # a gathering batch waits for the next request of an episode still stepping; the
                # bound only guards against a worker that stopped without saying so
                timeout = 0.02 if not batch else deadline - time.perf_counter() if max_wait_s else 1.0
                if batch and timeout <= 0:
                    break
                if not self._receive(timeout):
                    self.batch_timeouts += bool(batch and not max_wait_s)
                    break
                continue
            tag, request = self.requests.popleft()
            wid, slot, in_flight = tag
            self.in_flight[wid] = in_flight
            if slot is None:  # a worker's note that it has fewer episodes in flight
                continue
            if not batch:
                deadline = time.perf_counter() + max_wait_s
            batch.append(((wid, slot), request))
            held[wid] = held.get(wid, 0) + 1
        return batch

    def _receive(self, timeout: float) -> int:
        """Read every message the workers' pipes hold, waiting up to `timeout` s for the first;
        -> how many were read."""
        read = 0
        for conn in wait(list(self.policy_conns.values()), timeout):
            try:
                while True:
                    self.requests.append(conn.recv())
                    read += 1
                    if not conn.poll():
                        break
            except EOFError:  # that worker has exited; how (an error, a crash) comes from its process
                self.policy_conns = {w: c for w, c in self.policy_conns.items() if c is not conn}
                conn.close()
        if read and "first_request" not in self.core_marks:
            self.core_marks["first_request"] = cpu_share.core_mark()
        return read

    def _answer(self, batch: list, infer) -> None:
        if infer is None:
            raise ThawError("a worker asked for actions but this evaluation has no policy to answer")
        try:
            answers = infer([r for _, r in batch])
        except Exception as exc:
            # every worker is told, not only those in this batch: a worker stepping another episode,
            # or whose request waits behind this batch, would otherwise wait for an answer forever
            for conn in self.policy_conns.values():
                try:
                    conn.send((None, f"policy failed: {type(exc).__name__}: {exc}"))
                except OSError:  # a worker that is gone already
                    pass
            raise
        for ((wid, slot), _), answer in zip(batch, answers, strict=True):
            try:
                self.policy_conns[wid].send((slot, answer))
            except (KeyError, OSError):  # that worker died after asking: the run reports its exit code
                pass

    def _collect(self, alive: set, on_episode) -> int:
        """Handle every worker message waiting; -> episodes finished."""
        finished = 0
        while True:
            try:
                kind, wid, item, payload, frames = self.result_q.get_nowait()
            except queue.Empty:
                return finished
            if kind == "episode":
                finished += 1
                self.core_marks["last_episode"] = cpu_share.core_mark()
                on_episode(item, payload, frames)
            elif kind == "ready":
                self.ready_s[wid] = payload - self.started
            elif kind == "error":
                raise ThawError(f"env worker {wid} failed: {payload.strip().splitlines()[-1]}")
            else:
                if None not in payload:
                    self.spans[wid] = (payload[0] - self.started, payload[1] - self.started)
                self.env_cpu_s[wid] = frames  # an exit carries its envs' CPU seconds there
                alive.discard(wid)


def warm_tasks(items: list[tuple[str, int]], workers: int) -> list[str]:
    """The task each worker most likely runs first: the queue hands out items in order."""
    return [items[min(w, len(items) - 1)][0] for w in range(workers)] if items else []

