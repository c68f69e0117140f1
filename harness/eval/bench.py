"""Evaluation benchmarks (they print figures; they are not tests).

- episodes/minute with 1, 2, ... env workers: the demand side (how fast envs consume chunks)
- policy observations/s at batch 1, 4, 16: the supply side (how fast the policy answers)
- server latency: in-process call vs websocket round trip for the same request
Sizing as in vla-eval: add workers until their demand meets the policy's supply at the batch
size they produce.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time

import numpy as np

from harness.config_schema import RunConfig


def episodes_per_minute(cfg: RunConfig, checkpoint: str, workers: list[int]) -> list[dict]:
    from harness.eval.runner import evaluate

    rows = []
    for w in workers:
        run_cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, workers=w))
        n = len(cfg.eval.tasks or cfg.data.tasks or ()) or 3
        with tempfile.TemporaryDirectory(prefix="thaw-bench-eval-") as out:
            stats: dict = {}
            t0 = time.perf_counter()
            evaluate(run_cfg, checkpoint, 0, "bench", out, stats=stats)
            elapsed = time.perf_counter() - t0
        episodes = cfg.eval.episodes_per_task * n
        sizes = stats.get("batch_sizes") or [1]
        rows.append({"workers": w, "episodes": episodes, "seconds": elapsed, "episodes_per_min": 60 * episodes / elapsed,
                     "mean_batch": float(np.mean(sizes))})
    return rows


def format_episodes(rows: list[dict], label: str) -> str:
    base = rows[0]["episodes_per_min"]
    lines = [f"eval throughput, {label} (worker startup and env builds included)",
             f"{'workers':>7}  {'episodes':>8}  {'seconds':>8}  {'episodes/min':>12}  {'vs first':>8}  {'mean batch':>10}"]
    for r in rows:
        lines.append(f"{r['workers']:>7}  {r['episodes']:>8}  {r['seconds']:>8.1f}  {r['episodes_per_min']:>12.1f}  "
                     f"{r['episodes_per_min'] / base:>7.2f}x  {r['mean_batch']:>10.2f}")
    return "\n".join(lines)


def _request(runner, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    s = runner.image_size
    return {"images": {v: rng.integers(0, 256, (s, s, 3), dtype=np.uint8) for v in runner.views},
            "state": rng.normal(size=runner.state_dim).astype(np.float32),
            "instruction": "pick up the red cube", "noise_seed": seed}


def policy_throughput(runner, batches: list[int], iters: int = 10, warmup: int = 2) -> list[dict]:
    rows = []
    for b in batches:
        requests = [_request(runner, i) for i in range(b)]
        for _ in range(warmup):
            runner.infer(requests)
        times = []
        for _ in range(iters):
            t0 = time.perf_counter()
            runner.infer(requests)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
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
