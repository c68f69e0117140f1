"""The THAW alignment term: projector and cosine loss against cached teacher features."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Projector(nn.Module):
    """2-layer MLP D_s -> hidden -> D_t, sized from the (D_s, D_t) pair it is given."""

    def __init__(self, student_dim: int, teacher_dim: int, hidden: int = 0):
        super().__init__()
        hidden = hidden or max(student_dim, teacher_dim)
        self.net = nn.Sequential(nn.Linear(student_dim, hidden), nn.GELU(), nn.Linear(hidden, teacher_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def alignment_loss(projected: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """1 - cos(p(f_S_c), sg[f_T_c]), averaged over samples and views. Inputs [B, V, D_t]."""
    cos = F.cosine_similarity(projected.float(), teacher.detach().float(), dim=-1, eps=1e-8)
    return (1.0 - cos).mean()
