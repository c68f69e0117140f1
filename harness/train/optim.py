"""AdamW with one parameter group per part of the student (backbone, head, projector)."""

from __future__ import annotations

import torch

from harness.config_schema import TrainConfig


def param_groups(policy, cfg: TrainConfig) -> list[dict]:
    parts = {"backbone": (policy.backbone, cfg.backbone_lr), "head": (policy.head, cfg.head_lr)}
    if policy.projector is not None:
        parts["projector"] = (policy.projector, cfg.projector_lr)
    groups = []
    for name, (module, lr) in parts.items():
        params = [p for p in module.parameters() if p.requires_grad]
        # no weight decay on norms, biases and embeddings-as-vectors
        decay = [p for p in params if p.ndim >= 2]
        no_decay = [p for p in params if p.ndim < 2]
        lr = cfg.lr if lr is None else lr
        groups.append({"name": name, "params": decay, "lr": lr, "weight_decay": cfg.weight_decay})
        groups.append({"name": f"{name}_no_decay", "params": no_decay, "lr": lr, "weight_decay": 0.0})
    return [g for g in groups if g["params"]]


def build_optimizer(policy, cfg: TrainConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(param_groups(policy, cfg), betas=(0.9, 0.95), eps=1e-8)
