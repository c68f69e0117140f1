"""`thaw bench train-step`: what the alignment term costs per training step, and what the cache saves.

Three variants train side by side in one process, their steps interleaved so machine drift
hits all equally: the baseline (lambda = 0), the distilled student reading teacher rows from
the offline cache, and the distilled student running a teacher online on every batch (what
the cache avoids). Each step is collate + forward + backward + optimizer step.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from harness.batch import collate
from harness.config_schema import RunConfig
from harness.models.policy import QwenGR00T
from harness.train.loop import train_step
from harness.train.optim import build_optimizer


class RandomFrames:
    """In-memory samples with the dataset's keys; step time does not depend on pixel content."""

    def __init__(self, cfg: RunConfig, n: int = 64, episode_len: int = 16, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        V, S, h = len(cfg.model.views), cfg.model.image_size, cfg.model.head
        self.samples = [{"images": torch.randint(0, 256, (V, S, S, 3), dtype=torch.uint8, generator=g),
                         "instruction": "pick up the red cube", "state": torch.randn(h.state_dim, generator=g),
                         "actions": torch.randn(h.chunk, h.action_dim, generator=g),
                         "trajectory_id": i // episode_len, "base_index": i % episode_len} for i in range(n)]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict:
        return dict(self.samples[i])


def _variant(cfg: RunConfig, weight: float, teacher_dim: int) -> tuple[QwenGR00T, torch.optim.Optimizer]:
    align = dataclasses.replace(cfg.align, weight=weight, teacher_dim=teacher_dim)
    torch.manual_seed(cfg.train.seed)
    policy = QwenGR00T.build(cfg.model, align).train()
    return policy, build_optimizer(policy, cfg.train)


def step_time(cfg: RunConfig, dataset, steps: int = 20, warmup: int = 3, online_teacher: bool = True,
              teacher=None) -> list[dict[str, Any]]:
    """Median step time per variant; `teacher` (a harness.teachers Teacher) for the online variant."""
    from harness.cache import FeatureCache, write_cache

    B = cfg.train.per_device_batch
    g = torch.Generator().manual_seed(0)
    batches = [torch.randint(0, len(dataset), (B,), generator=g).tolist() for _ in range(warmup + steps)]
    with tempfile.TemporaryDirectory(prefix="thaw-bench-") as tmp:  # the cache and tiny teacher go with it
        if online_teacher and teacher is None:
            teacher = _tiny_teacher(cfg, Path(tmp) / "teacher")
        dim = teacher.info.dim if teacher is not None else (cfg.align.teacher_dim or 32)
        keys = sorted({(dataset[i]["trajectory_id"], dataset[i]["base_index"]) for b in batches for i in b})
        feats = torch.randn(len(keys), len(cfg.model.views), dim).numpy()
        cache = FeatureCache.open(write_cache(Path(tmp) / "cache", keys, feats, {"views": list(cfg.model.views)}))
        variants = {"baseline": (*_variant(cfg, 0.0, dim), None),
                    "distilled (cache)": (*_variant(cfg, cfg.align.weight or 0.5, dim), "cache")}
        if online_teacher:
            variants["distilled (online teacher)"] = (*_variant(cfg, cfg.align.weight or 0.5, dim), "online")
        times: dict[str, list[float]] = {v: [] for v in variants}
        params = {v: [q for q in policy.parameters() if q.requires_grad] for v, (policy, _, _) in variants.items()}
        for i, idx in enumerate(batches):
            for name, (policy, opt, source) in variants.items():
                t0 = time.perf_counter()
                batch = collate([dataset[j] for j in idx])
                if source == "cache":
                    batch["teacher_features"] = torch.from_numpy(
                        cache.lookup(batch["trajectory_id"].numpy(), batch["base_index"].numpy())).float()
                elif source == "online":
                    batch["teacher_features"] = teacher.features(batch)
                train_step(policy, opt, [batch], 1, params[name], grad_clip=0.0)  # the trainer's own step
                opt.step()
                if i >= warmup:
                    times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["baseline"])
    return [{"variant": v, "median_ms": 1000 * statistics.median(t), "ratio": statistics.median(t) / base,
             "steps": steps, "batch": B} for v, t in times.items()]


def _tiny_teacher(cfg: RunConfig, folder: Path):
    """A Cosmos-style Qwen3-VL reasoner teacher of the tiny architecture, random weights, in `folder`."""
    from harness.models.backbone import save_random_backbone
    from harness.teachers.qwen_vl import QwenVLReasonerTeacher

    save_random_backbone("qwen3_vl", "tiny", folder, image_size=cfg.model.image_size, seed=1)
    return QwenVLReasonerTeacher.from_pretrained(folder, cfg.model.views, layer="final")


def format_step_time(rows: list[dict[str, Any]], label: str) -> str:
    lines = [f"training step time, {label} (per-device batch {rows[0]['batch']}, median of {rows[0]['steps']} steps, "
             "variants interleaved)", f"{'variant':<28} {'median ms':>10} {'vs baseline':>12}"]
    lines += [f"{r['variant']:<28} {r['median_ms']:>10.2f} {r['ratio']:>12.3f}" for r in rows]
    return "\n".join(lines)
