"""`thaw bench latency`: predict_action latency and peak memory, distilled vs baseline.

Both variants are built as trained (the distilled one with its projector) and exported (projector
dropped) in one process, one after the other; what is measured is the export loaded back, as
deployed. Peak memory: each export alone in a fresh process. Latency: both exports in one process
with their calls interleaved, so the ratio is measured side by side; that is the second memory
process, once its peak is read. Three processes, not one per measurement: each pays the imports
of torch and transformers (seconds on a CPU). Which kernels ran (Qwen3.5's
fused linear-attention packages or transformers' PyTorch fallbacks, the attention implementation)
is observed on the first call of each export (`harness.models.kernels`).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from harness.config import load_config
from harness.models.kernels import format_kernels, observe_kernels

GIB = 2**30


def _peak_rss_gib() -> float:
    # ru_maxrss counts KiB on Linux (bytes on macOS, which this harness does not target)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / GIB


def _export(preset, overrides, folders: dict[str, str]) -> None:
    """Build each variant as trained (distilled: with its projector) and write its deployable export."""
    from harness.models.policy import QwenGR00T

    cfg = load_config(preset, overrides=overrides)
    for variant, folder in folders.items():
        align = cfg.align if variant == "distilled" else dataclasses.replace(cfg.align, weight=0.0)
        torch.manual_seed(0)
        QwenGR00T.build(cfg.model, align).save_pretrained(folder, deploy=True)  # freed before the next is built


def _load(folder, device):
    from harness.models.policy import QwenGR00T

    policy = QwenGR00T.from_pretrained(folder, device=device)
    return policy.cfg, policy


def _inputs(model_cfg):
    V, S = len(model_cfg.views), model_cfg.image_size
    gen = torch.Generator().manual_seed(0)
    images = torch.randint(0, 255, (1, V, S, S, 3), dtype=torch.uint8, generator=gen)
    state = torch.randn(1, model_cfg.head.state_dim, generator=gen)
    return images, ["pick up the red cube and place it in the bin"], state


def _timed_call(policy, inputs, device) -> float:
    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    policy.predict_action(*inputs)
    if cuda:
        torch.cuda.synchronize()
    return time.perf_counter() - t0


def _memory(folder, device, warmup) -> dict[str, Any]:
    """Peak memory of one exported policy alone (own process), after a few calls."""
    cfg, policy = _load(folder, device)
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    inputs = _inputs(cfg)
    # the first warm-up call, watched: which kernels (fused packages or transformers' fallbacks) ran
    kernels = observe_kernels(policy.backbone.vlm, policy.backbone.hf_config,
                              lambda: _timed_call(policy, inputs, device))
    for _ in range(max(warmup, 1) - 1):
        _timed_call(policy, inputs, device)
    peak = torch.cuda.max_memory_allocated() / GIB if device.startswith("cuda") else _peak_rss_gib()
    return {"params": sum(p.numel() for p in policy.parameters()), "peak_gib": peak,
            "peak_kind": "CUDA allocated" if device.startswith("cuda") else "process peak RSS", "kernels": kernels}


def _latency(folders, device, iters, warmup) -> dict[str, list[float]]:
    """Both exported policies in one process, calls interleaved, so drift hits them equally."""
    loaded = {v: _load(f, device) for v, f in folders.items()}
    inputs = _inputs(loaded["baseline"][0])
    times = {v: [] for v in loaded}
    for i in range(warmup + iters):
        for v, (_, policy) in loaded.items():
            t = _timed_call(policy, inputs, device)
            if i >= warmup:
                times[v].append(t)
    return times


def _memory_then_latency(folders, device, iters, warmup) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """The last variant's peak memory alone, then both variants' latency in the same process."""
    return _memory(folders[list(folders)[-1]], device, warmup), _latency(folders, device, iters, warmup)


def _child(queue, fn, threads, *args):
    try:
        if threads:
            torch.set_num_threads(threads)
        queue.put(fn(*args))
    except BaseException as exc:  # report, do not hang the parent
        queue.put({"error": f"{type(exc).__name__}: {exc}"})


def _in_process(fn, threads, *args):
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue, fn, threads, *args))
    proc.start()
    result = queue.get()
    proc.join()
    if isinstance(result, dict) and "error" in result:
        raise RuntimeError(f"benchmark process failed: {result['error']}")
    return result


def latency(preset: str | None, overrides: list[str], device: str = "cpu", iters: int = 20, warmup: int = 3,
            threads: int | None = None) -> list[dict[str, Any]]:
    cfg = load_config(preset, overrides=overrides)  # fail fast on bad input, in this process
    if cfg.align.weight == 0:
        overrides = [*overrides, "align.weight=0.5"]
    variants = ("baseline", "distilled")
    with tempfile.TemporaryDirectory(prefix="thaw-bench-") as tmp:
        folders = {v: str(Path(tmp) / v) for v in variants}
        _in_process(_export, threads, preset, overrides, folders)
        first, last = variants
        results = [{"variant": first, **_in_process(_memory, threads, folders[first], device, warmup)}]
        memory, times = _in_process(_memory_then_latency, threads, folders, device, iters, warmup)
        results.append({"variant": last, **memory})
    for r in results:
        t = sorted(times[r["variant"]])
        r.update(median_ms=1000 * statistics.median(t), p90_ms=1000 * t[int(0.9 * (len(t) - 1))], iters=iters)
    return results


def format_latency(results: list[dict[str, Any]], label: str, device: str) -> str:
    base, dist = results
    lines = [f"predict_action latency, {label} on {device} (one backbone prefill + flow steps, batch 1)",
             f"{'variant':<10} {'params':>14} {'median ms':>10} {'p90 ms':>9} {'peak GiB':>8}  ({base['peak_kind']})"]
    for r in results:
        lines.append(f"{r['variant']:<10} {r['params']:>14,} {r['median_ms']:>10.2f} {r['p90_ms']:>9.2f} {r['peak_gib']:>8.3f}")
    lines.append(f"distilled/baseline: latency {dist['median_ms'] / base['median_ms']:.2f}, "
                 f"memory {dist['peak_gib'] / base['peak_gib']:.2f}, params {dist['params'] / base['params']:.2f} "
                 f"(median of {base['iters']} calls each)")
    lines.append(format_kernels(base["kernels"]))
    if dist["kernels"] != base["kernels"]:
        lines.append(f"distilled {format_kernels(dist['kernels'])}")
    return "\n".join(lines)
