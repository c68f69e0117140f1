"""Environment worker processes and a policy that answers their requests in batches.

The evaluating process owns the policy (one copy, on its device); N spawned workers each own
their envs, and each asks it for its next (task, episode) item when a slot is free: one of the
task whose env that slot already holds while one is left (`TaskAffinity`). A worker that needs a chunk sends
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
(harness.sim.cpu_share): N workers never start N x cores renderer and BLAS threads. Where the
workers and this process outnumber the cores, the workers run nicer than this process, which
every one of them waits on.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import os
import queue
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection, wait

from harness.errors import ThawError
from harness.eval.executor import EpisodeExecutor, EpisodeSpec
from harness.eval.failures import FailureStreak
from harness.sim import cpu_share
from harness.sim.affinity import TaskAffinity


def _worker_main(wid: int, spec: EpisodeSpec, slots: int, warm: list, conn: Connection, results,
                 threads: int, niceness: int) -> None:
    if niceness:
        os.nice(niceness)
    cpu_share.limit_this_process(threads)
    # one executor per slot: its own envs, so the episodes in flight never share a simulator
    executors = [EpisodeExecutor(spec) for _ in range(slots if spec.kind == "model" else 1)]
    active: dict[int, tuple] = {}  # slot -> (item, its episode generator)
    asking: set[int] = set()  # slots whose next item the evaluating process has not sent yet
    span = [None, None]  # wall-clock times its first episode started and its last one ended
    # where its time went between them (seconds): inside its episodes' own code (resets, physics,
    # renders, making requests), blocked on its pipe (no slot could step: every one waits for an
    # answer or an item), and each request's round trip (sent to answered, whatever it did meanwhile)
    spent = {"env_s": 0.0, "wait_s": 0.0, "round_trip_s": 0.0, "requests": 0}
    sent: dict[int, float] = {}  # slot -> when its request went out
    clock = time.perf_counter

    def ask(slot: int) -> None:
        asking.add(slot)
        conn.send(("item", slot, None))

    try:
        for slot, task in enumerate(warm[:1]):
            if task is not None:
                executors[slot].env(task)
        results.put(("ready", wid, None, time.time(), None))
        for slot, task in enumerate(warm[1:len(executors)], 1):  # while the policy is still loading
            if task is not None:
                executors[slot].env(task)
        for slot in range(len(executors)):
            ask(slot)
        while active or asking:
            t0 = clock()
            kind, slot, payload = conn.recv()
            t1 = clock()
            if span[0] is not None:
                spent["wait_s"] += t1 - t0
            if kind == "act":
                spent["round_trip_s"] += t1 - sent.pop(slot)
            if kind == "fail":  # the policy failed; the evaluating process reports why
                raise RuntimeError(payload)
            if kind == "item":
                asking.discard(slot)
                if payload is None:  # nothing left for this slot
                    continue
                span[0] = span[0] or time.time()
                item, steps = payload, executors[slot].episode(*payload)
            else:
                item, steps = active.pop(slot)
            try:
                # a scripted episode never asks for anything: it runs to its end in this first step
                request = next(steps) if kind == "item" else steps.send(payload)
            except StopIteration as done:
                spent["env_s"] += clock() - t1
                results.put(("episode", wid, item, *done.value))
                ask(slot)
                continue
            spent["env_s"] += clock() - t1
            active[slot] = (item, steps)
            sent[slot] = clock()
            spent["requests"] += 1
            conn.send(("act", slot, request))
        span[1] = time.time()
    except BaseException:
        results.put(("error", wid, None, traceback.format_exc(), None))
    finally:
        out = {"span": span, "spent": spent, "env_cpu_s": sum(executor.cpu_s() for executor in executors),
               "env_builds": sum(executor.builds for executor in executors), "niceness": os.nice(0)}
        try:
            for executor in executors:
                executor.close()
        finally:
            results.put(("exit", wid, None, out, None))


class EnvWorkerPool:
    """`workers` spawned env processes, started at once; `run` hands them their items.

    `warm[w][s]` (if given) is the task worker w builds slot s's env for as soon as it starts,
    before any item arrives (`warm_tasks`): the evaluating process can load its policy meanwhile.
    Each free slot asks this process for its next item, which `TaskAffinity` picks: one of the task
    whose env that slot holds while one is left, so W workers evaluating T tasks build about T + W
    envs, not the W x T a shared queue in task order makes them build."""

    def __init__(self, spec: EpisodeSpec, workers: int, warm: list[list[str]] | None = None, slots: int = 1):
        if workers < 1 or slots < 1:
            raise ValueError("EnvWorkerPool needs workers >= 1 and slots >= 1")
        ctx = mp.get_context("spawn")  # fork would copy torch threads and GL state into children
        self.workers, self.spec = workers, spec
        self.streak = FailureStreak()  # failed policy batches in a row
        self.slots = slots if spec.kind == "model" else 1  # scripted episodes never wait on anything
        self.result_q = ctx.Queue()
        pipes = [ctx.Pipe() for _ in range(workers)]  # (this end, the worker's end), one per worker
        self.policy_conns = {w: ours for w, (ours, _) in enumerate(pipes)}  # those still open
        self.wid_of = {id(ours): w for w, (ours, _) in enumerate(pipes)}
        self.requests: collections.deque = collections.deque()  # received, not yet in a batch
        # the policy's process is busy too: with one worker the two alternate, and a torch pool sized
        # to the machine spins on the core the worker is rendering on
        self.threads = cpu_share.threads_per_process(workers + 1)
        self.niceness = cpu_share.worker_niceness(workers)  # and with too few cores the policy goes first
        self.warm = [list(warm[w]) if warm and w < len(warm) else [] for w in range(workers)]
        self.started = time.time()
        self.ready_s: dict[int, float] = {}  # worker -> seconds from the pool's start to its env built
        self.spans: dict[int, tuple] = {}  # worker -> its first episode's start, last one's end (pool seconds)
        self.env_cpu_s: dict[int, float] = {}  # worker -> its envs' CPU seconds (EpisodeExecutor.cpu_s)
        self.env_builds: dict[int, int] = {}  # worker -> the envs it built
        self.spent: dict[int, dict] = {}  # worker -> where its episodes' time went (_worker_main)
        self.forwards: dict[int, list] = {}  # batch size -> [calls, wall seconds in the policy's infer]
        self.niceness_seen: dict[int, int] = {}  # worker -> its niceness as it exited
        self.procs = [ctx.Process(target=_worker_main, daemon=True,
                                  args=(w, spec, self.slots, self.warm[w], pipes[w][1], self.result_q, self.threads,
                                        self.niceness))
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
        self.plan = TaskAffinity(items, lambda item: item[0], step_limits(self.spec, items),
                                 last={(w, s): task for w, tasks in enumerate(self.warm)
                                       for s, task in enumerate(tasks[:self.slots])})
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
                stats["env_builds"] = sum(self.env_builds.values())
                stats["worker_spent"] = [self.spent[w] for w in sorted(self.spent)]
                stats["forward_wall"] = {b: list(c) for b, c in sorted(self.forwards.items())}
                stats["worker_niceness"] = [self.niceness_seen[w] for w in sorted(self.niceness_seen)]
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
            wid, (kind, slot, request) = self.requests.popleft()
            if kind == "item":  # a free slot: its next item goes at once, the worker is waiting for it
                self._hand_item(wid, slot)
                continue
            if not batch:
                deadline = time.perf_counter() + max_wait_s
            batch.append(((wid, slot), request))
            held[wid] = held.get(wid, 0) + 1
        return batch

    def _hand_item(self, wid: int, slot: int) -> None:
        item = self.plan.next((wid, slot))
        if item is None:  # one episode fewer in flight on that worker: a gathering batch must not wait for it
            self.in_flight[wid] -= 1
        try:
            self.policy_conns[wid].send(("item", slot, item))
        except (KeyError, OSError):  # that worker died after asking: the run reports its exit code
            pass

    def _receive(self, timeout: float) -> int:
        """Read every message the workers' pipes hold, waiting up to `timeout` s for the first;
        -> how many were read."""
        read = 0
        for conn in wait(list(self.policy_conns.values()), timeout):
            try:
                while True:
                    self.requests.append((self.wid_of[id(conn)], conn.recv()))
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
            t0 = time.perf_counter()
            answers = infer([r for _, r in batch])
            calls = self.forwards.setdefault(len(batch), [0, 0.0])
            calls[0] += 1
            calls[1] += time.perf_counter() - t0
            self.streak.ok()
        except Exception as exc:
            try:  # a transient failure: the batch's episodes end as policy errors, the others go on
                answers = [self.streak.failed(exc, "policy_error", "policy batch")] * len(batch)
            except Exception:
                # the policy failed LIMIT times in a row: the run stops. Every worker is told, not
                # only those in this batch: a worker stepping another episode, or whose request
                # waits behind this batch, would otherwise wait for an answer forever
                for conn in self.policy_conns.values():
                    try:
                        conn.send(("fail", None, f"policy failed: {type(exc).__name__}: {exc}"))
                    except OSError:  # a worker that is gone already
                        pass
                raise
        for ((wid, slot), _), answer in zip(batch, answers, strict=True):
            try:
                self.policy_conns[wid].send(("act", slot, answer))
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
                if None not in payload["span"]:
                    self.spans[wid] = tuple(t - self.started for t in payload["span"])
                self.env_cpu_s[wid], self.env_builds[wid] = payload["env_cpu_s"], payload["env_builds"]
                self.spent[wid] = payload["spent"]
                self.niceness_seen[wid] = payload["niceness"]
                alive.discard(wid)


def step_limits(spec: EpisodeSpec, items: list[tuple[str, int]]) -> dict[str, int]:
    """Each task's step limit: what one of its episodes costs at most, and a failing one costs."""
    from harness.sim.registry import get_benchmark

    return get_benchmark(spec.benchmark).step_limits(sorted({task for task, _ in items}), spec.max_steps)


def warm_tasks(spec: EpisodeSpec, items: list[tuple[str, int]], workers: int, slots: int) -> list[list[str]]:
    """The task each worker's slots most likely run first: where `TaskAffinity` sends them when
    they ask in turn (every worker's first slot, then every second one)."""
    plan = TaskAffinity(items, lambda item: item[0], step_limits(spec, items))
    first = {(w, s): plan.next((w, s)) for s in range(slots) for w in range(workers)}
    return [[item[0] if item else None for item in (first[w, s] for s in range(slots))] for w in range(workers)]
