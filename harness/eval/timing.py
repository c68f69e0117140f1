"""Evaluation benchmarks (they print figures; they are not tests).

- episodes/minute with 1, 2, ... env workers: the demand side (how fast envs consume chunks),
  beside the physical limit of the same episodes (harness.sim.limits: physics, renders, policy)
- policy observations/s at batch 1, 4, 16: the supply side (how fast the policy answers)
- server latency: in-process call vs websocket round trip for the same request
Sizing as in vla-eval: add workers until their demand meets the policy's supply at the batch
size they produce.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import tempfile
import time

import numpy as np

from harness.config_schema import RunConfig
from harness.sim import cpu_share


def _timed_evaluation(cfg: RunConfig, checkpoint: str, render_every_step: bool) -> dict:
    """One evaluation as `thaw eval` runs it, timed from the start of its process's work."""
    from harness.sim.cpu_share import core_mark, idle_and_stolen_shares

    t0, start = time.perf_counter(), core_mark()
    wall0 = start[0]
    from harness import results
    from harness.eval.runner import evaluate

    with tempfile.TemporaryDirectory(prefix="thaw-bench-eval-") as out:
        stats: dict = {}
        run_id = evaluate(cfg, checkpoint, 0, "bench", out, stats=stats, render_every_step=render_every_step)
        elapsed = time.perf_counter() - t0
        stats["stolen_s"] = core_mark()[2] - start[2]
        marks = stats.get("core_marks") or {}
        if "first_request" in marks and "last_episode" in marks:
            stats["idle"] = {"start-up": idle_and_stolen_shares(start, marks["first_request"])[0],
                             "episodes": idle_and_stolen_shares(marks["first_request"], marks["last_episode"])[0]}
        episodes = results.read_episodes(results.run_dir(out, run_id))
    if stats.get("worker_span_s"):  # what of the run came before the first episode, and after the last
        offset = stats["pool_started"] - wall0
        stats["before_s"] = offset + min(a for a, _ in stats["worker_span_s"])
        stats["after_s"] = elapsed - offset - max(b for _, b in stats["worker_span_s"])
    return {"seconds": elapsed, "episodes": episodes, "stats": stats}


def episodes_per_minute(cfg: RunConfig, checkpoint: str, workers: list[int], render_every_step: bool = False,
                        slots: list[int] | None = None, rounds: int = 1) -> list[dict]:
    """Each (env slots, worker count) evaluated in a fresh process: every row pays the same imports,
    policy load, worker start-up and env builds (in one process the first row would pay the imports
    alone).

    With `rounds` > 1 every row runs that many times, the rows taking turns, so that each round
    measures all of them within minutes of each other: a row is its median round, "vs first" the
    median of the ratios within each round (a machine whose speed drifts moves a round's rows together)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    runs: dict[tuple[int, int], list[dict]] = {}
    for _ in range(rounds):
        for s in slots or [cfg.eval.env_slots]:
            for w in workers:
                run_cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, workers=w, env_slots=s))
                with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
                    run = pool.submit(_timed_evaluation, run_cfg, checkpoint, render_every_step).result()
                runs.setdefault((s, w), []).append(_episodes_row(w, run))
    return median_rounds(runs, workers[0])


def median_rounds(runs: dict[tuple[int, int], list[dict]], first_workers: int) -> list[dict]:
    """{(slots, workers): that row's runs, one per round} -> one row each: its median round, with
    "vs first" the median over rounds of its rate against the same round's row with `first_workers`
    workers and the same slots."""
    rows = []
    for (s, _), taken in runs.items():
        first = runs[(s, first_workers)]
        ratios = [r["episodes_per_min"] / f["episodes_per_min"] for r, f in zip(taken, first, strict=True)]
        row = sorted(taken, key=lambda r: r["episodes_per_min"])[len(taken) // 2]
        rows.append({**row, "rounds": [r["episodes_per_min"] for r in taken], "vs_first": statistics.median(ratios),
                     "vs_first_range": (min(ratios), max(ratios))})
    return rows


def _episodes_row(workers: int, run: dict) -> dict:
    episodes, stats, elapsed = run["episodes"], run["stats"], run["seconds"]
    sizes = stats.get("batch_sizes") or [1]
    # each worker's time from its first episode's start to its last one's end (in-process: the
    # episodes' own times); with several slots a worker's episodes overlap, so their sum is not it
    busy = float(np.mean(stats["worker_busy_s"])) if stats.get("worker_busy_s") else \
        sum(e["wall_s"] for e in episodes)
    ready = stats.get("worker_ready_s") or [0.0]
    return {"workers": workers, "slots": stats.get("env_slots", 1), "episodes": len(episodes), "seconds": elapsed,
            "episodes_per_min": 60 * len(episodes) / elapsed,
            "in_episode_per_min": 60 * len(episodes) / busy, "mean_batch": float(np.mean(sizes)),
            "startup_s": max(ready), "before_s": stats.get("before_s", 0.0),
            "after_s": stats.get("after_s", 0.0), "idle": stats.get("idle"),
            "env_cpu_s": stats.get("env_cpu_s", 0.0), "env_builds": stats.get("env_builds", 0),
            "policy_cpu": stats.get("policy_cpu", {}), "stolen_s": stats.get("stolen_s", 0.0),
            "worker_spent": stats.get("worker_spent", []), "forward_wall": stats.get("forward_wall", {}),
            "rows": [{k: e[k] for k in ("task", "steps", "queries")} for e in episodes]}


def best_batch(row: dict, max_batch: int) -> int:
    """The largest batch a run's requests could form: one per episode in flight."""
    return min(max(1, row["workers"]) * row["slots"], max_batch)


def physical_limits(cfg: RunConfig, checkpoint: str, rows: list[dict], render_every_step: bool = False,
                    runner=None) -> dict:
    """The rate one core sustains for each part of these runs' episodes, and the ideal episodes/min
    of each run: its own episodes' work (steps, renders, policy calls) spread over the cores it can
    keep busy at once with nothing else running (harness.sim.limits.ideal_per_minute). Policy calls
    are timed on one thread at the batch a run's episodes in flight could at best form.

    Each run also gets the same ideal at the speed the machine had during that run (`ideal_at_speed`):
    its envs' and its policy's CPU seconds (harness.sim.env, PolicyRunner.cpu) against what the
    same steps, renders and calls cost alone here. A machine whose cores change speed from one
    minute to the next then still tells how much of what its cores did was the episodes' work."""
    from harness.eval.runner import _policy_meta
    from harness.sim import cpu_share, limits

    meta = _policy_meta(checkpoint)
    views = meta.get("views", ("agentview",))
    size = meta.get("image_size", cfg.data.camera_size)
    tasks = sorted({e["task"] for r in rows for e in r["rows"]})
    sims = {t: limits.measure(cfg.data.benchmark, t, size, views) for t in tasks}
    policy: dict[int, float] = {}  # batch -> core-seconds per observation
    if meta["kind"] == "model":
        import torch

        from harness.eval.policies import PolicyRunner

        runner = runner or PolicyRunner(meta["folder"], "cpu")
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            # the batches the runs could best form, and those they did form (to price their own calls)
            sizes = {1, *(best_batch(r, cfg.eval.max_batch) for r in rows), *(b for r in rows for b in r["policy_cpu"])}
            policy = {row["batch"]: 1 / row["obs_per_s"] for row in policy_throughput(runner, sorted(sizes), iters=10)}
        finally:
            torch.set_num_threads(threads)
    cores = cpu_share.available_cores()
    replan = cfg.eval.replan_every
    for r in rows:
        per_obs = policy.get(best_batch(r, cfg.eval.max_batch), 0.0)
        env_work = policy_work = policy_wait = 0.0
        for e in r["rows"]:
            renders = e["steps"] if render_every_step else e["steps"] // replan  # beyond the reset's
            env_work += sims[e["task"]].work_seconds(1, e["steps"], renders)
            policy_work += e["queries"] * per_obs
            policy_wait += e["queries"] * policy.get(1, 0.0)
        n = len(r["rows"])
        work = {"env": env_work / n, "policy": policy_work / n, "wait": policy_wait / n}
        r["ideal_per_min"] = _ideal(r, work, cores)
        # the same work at the speed this machine had while the run went: each part's time alone
        # against its CPU time in the run (a host that slows a core by half halves both)
        r["env_speed"] = env_work / r["env_cpu_s"] if r["env_cpu_s"] else 1.0
        calls_alone = sum(c * b * policy[b] for b, (c, _) in r["policy_cpu"].items())
        calls_here = sum(s for _, s in r["policy_cpu"].values())
        r["policy_speed"] = calls_alone / calls_here if calls_here else 1.0
        # and on the share of the cores' time the host left to this machine (steal: no CPU time shows
        # it; counted over every core of the machine, not only those this process may use)
        r["stolen"] = min(1.0, r["stolen_s"] / ((os.cpu_count() or cores) * r["seconds"]))
        r["ideal_at_speed"] = _ideal(r, work, cores, r["env_speed"], r["policy_speed"]) * (1 - r["stolen"])
    return {"sims": sims, "policy_s": policy, "cores": cores}


def _ideal(row: dict, work: dict, cores: int, env_speed: float = 1.0, policy_speed: float = 1.0) -> float:
    """A run's ideal episodes/min from its per-episode work (core-seconds alone), each part's work
    slowed by its speed factor."""
    from harness.sim.limits import ideal_per_minute

    return ideal_per_minute(work["env"] / env_speed, row["workers"] or 1, cores,
                            policy_seconds=work["policy"] / policy_speed,
                            overlapped=row["workers"] > 0 and row["slots"] > 1,
                            policy_wait_seconds=work["wait"] / policy_speed)


def format_episodes(rows: list[dict], label: str, limit: dict | None = None) -> str:
    rounds = max(len(r.get("rounds", [0])) for r in rows)
    lines = [f"eval throughput, {label} (each row a fresh process: imports, policy load, worker start-up and "
             "env builds included)"]
    if limit:
        for sim in limit["sims"].values():
            renders = ", ".join(f"{v} {r:.0f}/s" for v, r in sim.renders_per_s.items())
            lines.append(f"  one core, {sim.task}: physics-only {sim.physics_steps_per_s:.0f} steps/s | renders per view: "
                         f"{renders} | reset {1e3 * sim.reset_s:.0f} ms")
        if limit["policy_s"]:
            lines.append("  one core, policy: " + ", ".join(f"{1 / s:.0f} obs/s at batch {b}"
                                                            for b, s in limit["policy_s"].items()))
        lines.append(f"  ideal = these rates on the cores a run can keep busy at once ({limit['cores']} at most: "
                     "its workers, and with 2+ slots the policy beside them), nothing else running")
    head = (f"{'workers':>7}  {'slots':>5}  {'episodes':>8}  {'seconds':>8}  {'start-up s':>10}  {'before s':>8}  "
            f"{'after s':>7}  {'env builds':>10}  {'idle start-up/episodes':>22}  {'episodes/min':>12}  {'vs first':>8}  "
            f"{'mean batch':>10}")
    if rounds > 1:
        head += f"  {'rounds: episodes/min':>20}  {'vs first':>11}"
    if limit:
        head += (f"  {'ideal/min':>9}  {'of ideal':>8}  {'run speed':>9}  {'stolen':>6}  {'ideal at it':>11}  "
                 f"{'of that':>7}  {'in episodes':>11}")
    lines.append(head)
    for r in rows:
        line = (f"{r['workers']:>7}  {r['slots']:>5}  {r['episodes']:>8}  {r['seconds']:>8.1f}  {r['startup_s']:>10.1f}  "
                f"{r['before_s']:>8.1f}  {r['after_s']:>7.1f}  {r['env_builds']:>10}  {_idle_cell(r.get('idle')):>22}  "
                f"{r['episodes_per_min']:>12.1f}  "
                f"{r['vs_first']:>7.2f}x  {r['mean_batch']:>10.2f}")
        if rounds > 1:
            low, high = min(r["rounds"]), max(r["rounds"])
            line += f"  {f'{low:.1f}-{high:.1f}':>20}  {'{:.2f}-{:.2f}x'.format(*r['vs_first_range']):>11}"
        if limit:
            ideal, at = r["ideal_per_min"], r["ideal_at_speed"]
            speed = f"{r['env_speed']:.2f}/{r['policy_speed']:.2f}"
            line += (f"  {ideal:>9.1f}  {r['episodes_per_min'] / ideal:>8.0%}  {speed:>9}  {r['stolen']:>6.0%}  {at:>11.1f}  "
                     f"{r['episodes_per_min'] / at:>7.0%}  {r['in_episode_per_min'] / at:>11.0%}")
        lines.append(line)
    if limit:
        lines.append("  of ideal: the whole run against the rates above, measured alone after the rows")
        lines.append("  run speed: env / policy work, its time alone over its CPU time in the run (this machine's "
                     "speed drifts: a core can run at half speed for seconds); stolen: the share of the cores' time "
                     "a hypervisor gave to others during the run (steal); ideal at it: the ideal at that speed on the "
                     "cores' time left; of that: the whole run; in episodes: the time workers spent inside episodes "
                     "(no start-up or env builds)")
    lines.append("  start-up: from the workers' spawn to the last one's first env built (the policy loads meanwhile); "
                 "before / after: the run's seconds before its first episode started and after its last one ended; "
                 "env builds: the envs the run built, one per slot per task it ran")
    lines.append("  idle: the share of the machine's cores' time that sat idle before the first request for actions "
                 "(imports, policy load, env builds: 0% means start-up was bound by the cores' work, not by waiting) "
                 "and from it to the last episode's end")
    lines.append("  vs first: against the first row with the same slots" +
                 (f"; rounds: each row ran {rounds} times, the rows taking turns; a row is its median round, vs first "
                  "the median of the ratios within each round, and the ranges are over the rounds" if rounds > 1 else ""))
    return "\n".join(lines)


def _idle_cell(idle: dict | None) -> str:
    return f"{idle['start-up']:.0%}/{idle['episodes']:.0%}" if idle else "-"


def _request(runner, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    s = runner.image_size
    return {"images": {v: rng.integers(0, 256, (s, s, 3), dtype=np.uint8) for v in runner.views},
            "state": rng.normal(size=runner.state_dim).astype(np.float32),
            "instruction": "pick up the red cube", "noise_seed": seed}


def policy_throughput(runner, batches: list[int], iters: int = 10, warmup: int = 2) -> list[dict]:
    """Median time per call at each batch size. The sizes take turns call by call, so a machine
    whose speed drifts during the measurement (other work, clock changes) slows every size alike
    and the ratios between them hold."""
    requests = {b: [_request(runner, i) for i in range(b)] for b in batches}
    for b in batches:
        for _ in range(warmup):
            runner.infer(requests[b])
    times: dict[int, list[float]] = {b: [] for b in batches}
    for _ in range(iters):
        for b in batches:
            t0 = time.perf_counter()
            runner.infer(requests[b])
            times[b].append(time.perf_counter() - t0)
    rows = []
    for b in batches:
        med = statistics.median(times[b])
        rows.append({"batch": b, "median_ms": med * 1e3, "obs_per_s": b / med})
    return rows


def format_throughput(rows: list[dict], label: str) -> str:
    lines = [f"policy throughput, {label}", f"{'batch':>5}  {'median ms':>9}  {'obs/s':>8}  {'vs batch 1':>10}"]
    for r in rows:
        lines.append(f"{r['batch']:>5}  {r['median_ms']:>9.2f}  {r['obs_per_s']:>8.1f}  "
                     f"{r['obs_per_s'] / rows[0]['obs_per_s']:>9.2f}x")
    return "\n".join(lines)


def serve_latency(runner, requests: int = 50, warmup: int = 5) -> dict:
    from harness.eval.client import PolicyClient
    from harness.eval.server import PolicyServer

    server = PolicyServer(runner, "127.0.0.1", 0)
    port = server.start_in_thread()
    local, remote, server_ms, equal = [], [], [], True
    try:
        with PolicyClient(f"ws://127.0.0.1:{port}") as client:
            for i in range(warmup + requests):
                req = _request(runner, i)
                obs = {k: req[k] for k in ("images", "state", "instruction")}
                t0 = time.perf_counter()
                a = runner.infer([req])[0]
                t_local = time.perf_counter() - t0
                out = client.infer(obs, noise_seed=req["noise_seed"])
                equal &= bool(np.array_equal(a, out["actions"]))
                if i >= warmup:
                    local.append(t_local * 1e3)
                    remote.append(out["timing"]["round_trip_ms"])
                    server_ms.append(out["timing"]["server_ms"])
    finally:
        server.stop()

    def pct(x, q):
        return float(np.percentile(x, q))

    return {"requests": requests, "in_process_p50": pct(local, 50), "round_trip_p50": pct(remote, 50),
            "round_trip_p95": pct(remote, 95), "server_p50": pct(server_ms, 50),
            "overhead_p50": pct(remote, 50) - pct(local, 50), "identical": equal}


def format_latency(r: dict, label: str) -> str:
    return (f"policy server latency, {label}, {r['requests']} requests over ws://127.0.0.1\n"
            f"  in-process p50 {r['in_process_p50']:.2f} ms | server-side p50 {r['server_p50']:.2f} ms | "
            f"round trip p50 {r['round_trip_p50']:.2f} ms, p95 {r['round_trip_p95']:.2f} ms | "
            f"transport overhead p50 {r['overhead_p50']:.2f} ms | actions identical to in-process: {r['identical']}")


def scene_rates(benchmark: str, tasks, image_size: int, views, steps: int = 200) -> dict:
    """One core's physics steps/s, renders/s per view and reset seconds over `tasks` of an in-process
    benchmark (harness.sim.limits), averaged as time is: an average episode's cost, not its rate."""
    from harness.sim import limits

    sims = [limits.measure(benchmark, t, image_size, tuple(views), steps=steps, render_step=True) for t in tasks]
    n = len(sims)
    return {"physics_steps_per_s": n / sum(1 / s.physics_steps_per_s for s in sims),
            "renders_per_s": {v: n / sum(1 / s.renders_per_s[v] for s in sims) for v in sims[0].renders_per_s},
            "reset_s": sum(s.reset_s for s in sims) / n,
            "render_step_s": sum(s.render_step_s for s in sims) / n}


def cpu_supply(checkpoint: str, batches: list[int], iters: int = 10) -> dict[int, float]:
    """The policy's observations/s at each batch on one CPU thread: a CPU node's supply per core."""
    import torch

    from harness.eval.policies import PolicyRunner, resolve_checkpoint

    runner = PolicyRunner(resolve_checkpoint(checkpoint), "cpu")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return {r["batch"]: r["obs_per_s"] for r in policy_throughput(runner, batches, iters=iters)}
    finally:
        torch.set_num_threads(threads)


def _ask_in_turn(conn, requests: list, gap_s: float) -> None:
    """A one-slot env worker's side of `call_round_trip`: send a request, wait for its answer, then
    be away `gap_s` (stepping its env, in a run) before the next; sends back each round trip (s)."""
    times = []
    for request in requests:
        t0 = time.perf_counter()
        conn.send(("act", 0, request))
        conn.recv()
        times.append(time.perf_counter() - t0)
        time.sleep(gap_s)
    conn.send(("done", 0, times))


def call_round_trip(checkpoint: str, gap_s: float, calls: int = 20, warmup: int = 3) -> dict:
    """What one policy call costs a worker that waits for it, on this machine's CPU: a spawned process
    sends batch-1 requests over a pipe, as an env worker does, and this process answers each with the
    policy on one thread, as the evaluating process does; between calls the asker is away `gap_s` (its
    env work per call), so this process idles as it does in a run. -> the median round trip, the
    median forward inside it, and the forward's median in a tight loop (policy_throughput's way).

    The round trip is more than a forward timed back to back: the transport, and a forward that
    starts on a core that idled meanwhile (docs/eval-planning.md)."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    import torch

    from harness.eval.policies import PolicyRunner, resolve_checkpoint

    runner = PolicyRunner(resolve_checkpoint(checkpoint), "cpu")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    ctx = mp.get_context("spawn")
    ours, theirs = ctx.Pipe()
    try:
        requests = [_request(runner, i) for i in range(warmup + calls)]
        loop = [statistics.median(_timed(runner, requests[:1]) for _ in range(5))]
        asker = ctx.Process(target=_ask_in_turn, args=(theirs, requests, gap_s), daemon=True)
        with cpu_share.children_threads(1):
            asker.start()
        theirs.close()
        forwards = []
        while True:
            if not wait([ours], 0.02):  # the pool's own wait for requests (harness.eval.workers)
                if not asker.is_alive():
                    raise RuntimeError(f"the asking process exited (code {asker.exitcode}) before its last call")
                continue
            kind, _, payload = ours.recv()
            if kind == "done":
                round_trips = payload
                break
            t0 = time.perf_counter()
            answer = runner.infer([payload])[0]
            forwards.append(time.perf_counter() - t0)
            ours.send(("act", 0, answer))
        asker.join(timeout=10)
        loop.append(statistics.median(_timed(runner, requests[:1]) for _ in range(5)))
    finally:
        torch.set_num_threads(threads)
        ours.close()
    return {"round_trip_s": statistics.median(round_trips[warmup:]), "forward_s": statistics.median(forwards[warmup:]),
            "forward_loop_s": statistics.median(loop), "gap_s": gap_s}


def _timed(runner, requests: list) -> float:
    t0 = time.perf_counter()
    runner.infer(requests)
    return time.perf_counter() - t0


def cpu_call_overhead(checkpoint: str, rates: dict, steps: int, replan_every: int) -> float:
    """A CPU node's `capacity.Node.call_overhead_s`: a waited-for call's round trip beyond the forward's
    time measured back to back, the asker away for one policy call's env work between calls."""
    from harness.eval.capacity import work_of

    work = work_of(rates, steps, replan_every)
    measured = call_round_trip(checkpoint, work.env_seconds / work.queries)
    return max(0.0, measured["round_trip_s"] - measured["forward_loop_s"])
