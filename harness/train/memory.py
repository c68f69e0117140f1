"""`thaw bench memory`: what training a preset's student needs per GPU, without its weights.

The student is built on the meta device (shapes, no storage), so the paper's 4B student is
counted on a laptop. Per GPU, for each strategy and precision:

    masters     fp32 weights (what the optimizer steps; harness.train keeps them whatever the precision)
    grads       fp32 gradients of the trainable weights
    adam        AdamW's two fp32 moments
    compute     weight copies in the compute dtype while they are used: under DDP + bf16 autocast
                caches a bf16 copy of every weight; under FSDP the gathered units (root + 2 blocks,
                the one computing and the one prefetched)
    activations what autograd keeps for backward at train.per_device_batch (estimated, see below)

DDP replicates the first three on every GPU; FSDP divides them by the number of GPUs.

Activations are not guessed from a formula: the tiny architecture of the same family is run
once on CPU and every tensor autograd saves is counted (torch.autograd.graph.saved_tensors_hooks),
attributed to the block it was saved in (vision, text, head, other). Each kind's bytes per
(token x block width) then scale to the preset's architecture and shapes. With activation
checkpointing a backbone block keeps only its input, and one block at a time is recomputed.
"""

from __future__ import annotations

import dataclasses
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from harness.config_schema import RunConfig
from harness.errors import ThawError

GB = 1e9
CARDS = {"A100-80GB": 80 * GB, "RTX5090-32GB": 32 * GB}
PAPER_DEPLOY_GB = 1.86  # the paper's deployed 0.8B policy on an RTX 5090 (abstract, Sec. I)
KINDS = ("vision", "text", "head", "other")


def meta_student(cfg: RunConfig) -> nn.Module:
    """The preset's student at its real size on the meta device: no weights read or allocated."""
    from harness.models.policy import QwenGR00T

    model = dataclasses.replace(cfg.model, backbone=dataclasses.replace(cfg.model.backbone, weights=None))
    with torch.device("meta"):
        return QwenGR00T.build(model, cfg.align, dtype="float32")


def _blocks(policy: nn.Module) -> dict[nn.Module, str]:
    """Every repeated block of the student and its kind."""
    from harness.models.backbone import _vision_tower
    from harness.train.fsdp import block_modules

    vision = set(_vision_tower(policy.backbone.vlm).modules())
    head = set(policy.head.modules())
    embedding = policy.backbone.vlm.get_input_embeddings()
    return {m: "vision" if m in vision else "head" if m in head else "text"
            for m in block_modules(policy) if m is not embedding}


def _width(block: nn.Module) -> int:
    """Sum of the input widths of the block's projections: what its saved activations scale with."""
    total = 0
    for m in block.modules():
        if isinstance(m, nn.Linear):
            total += m.in_features
        elif isinstance(m, nn.MultiheadAttention):  # q, k, v in-projections are not nn.Linear
            total += 3 * m.embed_dim
    return total


def _hidden(block: nn.Module) -> int:
    """Width of the hidden state a block takes in (kept for backward under activation checkpointing)."""
    return next(m.in_features for m in block.modules() if isinstance(m, nn.Linear))


def tokens(policy: nn.Module, cfg: RunConfig, batch: int) -> dict[str, int]:
    """Tokens each kind of block processes for one batch at the config's shapes (read from the
    real processor and tokenizer: no weights needed). Vision blocks run before the 2x2 merge
    every family here applies, so on 4 patches per image token."""
    bb, V, S = policy.backbone, len(cfg.model.views), cfg.model.image_size
    enc = bb.processor(images=[np.zeros((S, S, 3), dtype=np.uint8)] * V, return_tensors="pt")
    image_tokens = sum(bb.family.image_token_counts(bb.hf_config, enc.get("image_grid_thw"), V))
    text = bb.tokenizer(["x" * 4 * cfg.model.max_instruction_tokens], add_special_tokens=False, truncation=True,
                        max_length=cfg.model.max_instruction_tokens)["input_ids"][0]
    length = image_tokens + 2 * V + len(text)  # one framed image run per view, then the instruction
    return {"vision": 4 * image_tokens * batch, "text": length * batch, "head": (cfg.model.head.chunk + 1) * batch}


def _units(policy, cfg, batch) -> dict[str, float]:
    """tokens x summed block width, per kind ("other" scales with the text tokens x text width)."""
    tok, blocks = tokens(policy, cfg, batch), _blocks(policy)
    units = {k: tok[k] * sum(_width(b) for b, kind in blocks.items() if kind == k) for k in tok}
    units["other"] = units["text"]
    return units


@contextmanager
def _attributed_saves(policy: nn.Module, saved: dict[str, int]):
    """Count the bytes of every tensor autograd saves (weights aside), by the block saving it."""
    current: list[str] = []
    handles = []
    def enter(kind):
        return lambda *_: current.append(kind) and None

    def leave(*_):  # a forward hook's return value would replace the block's output
        current.pop()

    for block, kind in _blocks(policy).items():
        handles.append(block.register_forward_pre_hook(enter(kind)))
        handles.append(block.register_forward_hook(leave))
    weights = {p.data_ptr() for p in policy.parameters()}
    seen: set[tuple[int, int]] = set()

    def pack(t):
        key = (t.untyped_storage().data_ptr(), t.storage_offset())
        if t.data_ptr() not in weights and key not in seen:  # a tensor saved by two ops is kept once
            seen.add(key)
            saved[current[-1] if current else "other"] += t.numel() * t.element_size()
        return t

    try:
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            yield
    finally:
        for h in handles:
            h.remove()


def measured_activations(cfg: RunConfig, batch: int) -> dict[str, int]:
    """Bytes autograd keeps for one training forward of `cfg`'s student (real weights, CPU, fp32)."""
    from harness.batch import collate
    from harness.models.policy import QwenGR00T
    from harness.train.timing import RandomFrames

    torch.manual_seed(0)
    policy = QwenGR00T.build(cfg.model, cfg.align, dtype="float32").train()
    data = RandomFrames(cfg, n=batch)
    b = collate([data[i] for i in range(batch)])
    if policy.projector is not None:
        b["teacher_features"] = torch.randn(batch, len(cfg.model.views), policy.projector.net[-1].out_features)
    saved = dict.fromkeys(KINDS, 0)
    with _attributed_saves(policy, saved):
        policy(b)
    return saved


def tiny_of(cfg: RunConfig) -> RunConfig:
    """The tiny architecture of the same family, with the preset's views and a small head and images."""
    bb = dataclasses.replace(cfg.model.backbone, arch="tiny", weights=None, gradient_checkpointing=False)
    head = dataclasses.replace(cfg.model.head, hidden=64, layers=2, heads=4)
    model = dataclasses.replace(cfg.model, backbone=bb, head=head, image_size=64)
    return dataclasses.replace(cfg, model=model)


def activation_coefficients(cfg: RunConfig, batch: int = 2) -> dict[str, float]:
    """Saved fp32 elements per (token x block width), per kind, measured on the tiny architecture."""
    tiny = tiny_of(cfg)
    saved = measured_activations(tiny, batch)
    units = _units(meta_student(tiny), tiny, batch)
    return {k: saved[k] / 4 / units[k] if units[k] else 0.0 for k in KINDS}


def estimated_activations(policy, cfg: RunConfig, coef: dict[str, float], batch: int, dtype_bytes: int,
                          checkpointing: bool = False) -> float:
    """Bytes of activations kept for backward at `batch` (per GPU)."""
    units = _units(policy, cfg, batch)
    full = {k: coef[k] * units[k] * dtype_bytes for k in KINDS}
    if not checkpointing:
        return sum(full.values())
    tok, blocks = tokens(policy, cfg, batch), _blocks(policy)
    kept = sum(tok[kind] * _hidden(b) * dtype_bytes for b, kind in blocks.items() if kind != "head")
    one = max(coef[kind] * tok[kind] * _width(b) * dtype_bytes for b, kind in blocks.items() if kind != "head")
    return kept + one + full["head"] + full["other"]


@dataclass(frozen=True)
class Budget:
    strategy: str
    precision: str
    gpus: int
    masters: float
    grads: float
    adam: float
    compute: float
    activations: float
    activations_ckpt: float

    @property
    def total(self) -> float:
        return self.masters + self.grads + self.adam + self.compute + self.activations

    @property
    def total_ckpt(self) -> float:
        return self.total - self.activations + self.activations_ckpt


def _numel(module: nn.Module, trainable: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable)


def budgets(cfg: RunConfig, gpus: int = 4, coef: dict[str, float] | None = None) -> dict[str, Any]:
    """Per-GPU training memory of `cfg`'s student under ddp/fsdp x fp32/bf16 on `gpus` GPUs."""
    policy = meta_student(cfg)
    coef = coef or activation_coefficients(cfg)
    P, T = _numel(policy), _numel(policy, trainable=True)
    blocks = list(_blocks(policy))
    in_blocks = {id(p) for b in blocks for p in b.parameters()}
    embedding = _numel(policy.backbone.vlm.get_input_embeddings())
    root = sum(p.numel() for p in policy.parameters() if id(p) not in in_blocks) - embedding
    gathered = root + 2 * max(max(_numel(b) for b in blocks), embedding)
    B = cfg.train.per_device_batch
    rows = []
    for strategy in ("ddp", "fsdp"):
        for precision in ("fp32", "bf16"):
            c = 2 if precision == "bf16" else 4
            shard = gpus if strategy == "fsdp" else 1
            compute = (2 * P if precision == "bf16" else 0) if strategy == "ddp" else c * gathered
            rows.append(Budget(strategy, precision, gpus, 4 * P / shard, 4 * T / shard, 8 * T / shard, compute,
                               estimated_activations(policy, cfg, coef, B, c),
                               estimated_activations(policy, cfg, coef, B, c, checkpointing=True)))
    deploy = P - (_numel(policy.projector) if policy.projector is not None else 0)
    return {"params": P, "trainable": T, "deploy_params": deploy, "batch": B, "rows": rows,
            "tokens": tokens(policy, cfg, 1), "coefficients": coef}


def format_budgets(name: str, b: dict[str, Any]) -> str:
    tok = b["tokens"]
    lines = [f"{name}: {b['params'] / 1e9:.3f}B parameters ({b['trainable'] / 1e9:.3f}B trainable), per-device batch "
             f"{b['batch']}, tokens per sample: {tok['text']} text, {tok['vision']} vision patches, {tok['head']} head",
             f"  deployed policy (projector dropped) in bf16: {2 * b['deploy_params'] / GB:.2f} GB of weights "
             f"(the paper's 0.8B policy runs in {PAPER_DEPLOY_GB} GB)",
             f"  {'strategy':<9}{'prec':<6}{'gpus':>4} {'masters':>8} {'grads':>7} {'adam':>7} {'compute':>8} "
             f"{'activ.':>7} {'total':>7} {'A100':>5} {'5090':>5} | {'act+ckpt':>8} {'total':>7} {'A100':>5} {'5090':>5}"]
    fits = lambda x: "  ".join("yes" if x <= cap else " no" for cap in CARDS.values())  # noqa: E731
    for r in b["rows"]:
        lines.append(f"  {r.strategy:<9}{r.precision:<6}{r.gpus:>4} {r.masters / GB:>8.1f} {r.grads / GB:>7.1f} "
                     f"{r.adam / GB:>7.1f} {r.compute / GB:>8.1f} {r.activations / GB:>7.1f} {r.total / GB:>7.1f}"
                     f" {fits(r.total):>11} | {r.activations_ckpt / GB:>8.1f} {r.total_ckpt / GB:>7.1f}"
                     f" {fits(r.total_ckpt):>11}")
    lines.append("  (GB = 1e9 bytes per GPU; A100 80 GB, RTX 5090 32 GB; act+ckpt: "
                 "model.backbone.gradient_checkpointing=true)")
    return "\n".join(lines)


# ---- measured: peak host memory of loading a saved student ------------------------------------
def allocation_peak(fn):
    """`fn()` and the most bytes of tensor memory it held at once beyond what was held before it,
    from the CPU allocator's own records (the profiler's memory events: every tensor allocation and
    free, and the file mappings safetensors hands torch). Unlike RSS it does not move with the
    imported libraries or the allocator's caching. Blind to buffers torch does not allocate (a
    pread buffer safetensors fills before converting it: one tensor at a time)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        out = fn()
    events = sorted(((e.start_ns(), e.nbytes()) for e in prof.profiler.kineto_results.events()
                     if e.name() == "[memory]"), key=lambda e: e[0])
    live = peak = 0
    for _, nbytes in events:
        live += nbytes
        peak = max(peak, live)
    return out, peak


_LOAD = """
import json, sys
import torch


def hwm():  # this process's peak RSS (VmHWM starts afresh at exec; ru_maxrss would keep the parent's)
    line = next(x for x in open("/proc/self/status") if x.startswith("VmHWM:"))
    return int(line.split()[1]) * 1024


from harness.config import load_config
from harness.models.backbone import VLBackbone
from harness.models.meta import weight_bytes
from harness.models.policy import QwenGR00T
from harness.train.memory import allocation_peak
kind, folder, preset = sys.argv[1:4]


def load():
    if kind == "backbone":  # the training path: model.backbone.weights, transformers' from_pretrained
        cfg = load_config(preset, overrides=[f"model.backbone.weights={folder}"])
        return VLBackbone.build(cfg.model)
    return QwenGR00T.from_pretrained(folder)  # the evaluation/export path: a policy folder


base = hwm()
model, tensors = allocation_peak(load)
with torch.no_grad():  # weights mapped from the file are paged in on first use: read each once
    for t in [*model.parameters(), *model.buffers()]:
        t.sum()
print(json.dumps({"weights": weight_bytes(model), "peak_rss": hwm(), "before_load": base, "peak_tensors": tensors}))
"""


def load_peak(kind: str, folder: str, preset: str) -> dict[str, float]:
    """Peak RSS of a fresh process loading `folder` ("backbone": an HF weights folder through the
    preset; "policy": a policy folder) and reading every weight once, against the bytes of weights
    it ends up holding; and the peak of tensor memory held at once while loading (`allocation_peak`)."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _LOAD, kind, folder, preset], capture_output=True, text=True)
    if out.returncode != 0:  # the child's own last line says why, not the script it ran
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise ThawError(f"loading the {kind} folder '{folder}' failed in its measuring process: {last}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def save_random_student(cfg: RunConfig, out: str) -> dict[str, str]:
    """A random-weight backbone folder of the preset's architecture and a policy folder built from it
    (deployment dtype, projector dropped), for `load_peak`."""
    from pathlib import Path

    from harness.models.backbone import save_random_backbone
    from harness.models.policy import QwenGR00T

    bb = cfg.model.backbone
    backbone = save_random_backbone(bb.family, bb.arch, Path(out) / "backbone", image_size=cfg.model.image_size)
    model = dataclasses.replace(cfg.model, backbone=dataclasses.replace(bb, weights=str(backbone)))
    policy = QwenGR00T.build(model, None)
    policy.save_pretrained(Path(out) / "policy", deploy=True)
    del policy
    return {"backbone": str(backbone), "policy": str(Path(out) / "policy")}


def format_load_peaks(name: str, peaks: dict[str, dict[str, float]]) -> str:
    lines = [f"{name}: peak host memory of loading the saved random-weight student in a fresh process "
             "(RSS: after reading every weight once)"]
    for kind, r in peaks.items():
        added = r["peak_rss"] - r["before_load"]  # what loading costs beyond the imported libraries
        lines.append(f"  {kind:<9} weights {r['weights'] / 2**30:6.2f} GiB, peak RSS {r['peak_rss'] / 2**30:6.2f} GiB, "
                     f"{added / 2**30:.2f} GiB above the {r['before_load'] / 2**30:.2f} GiB before loading "
                     f"({added / r['weights']:.2f}x the weights); tensors at once "
                     f"{r['peak_tensors'] / 2**30:.2f} GiB ({r['peak_tensors'] / r['weights']:.2f}x)")
    return "\n".join(lines)
