"""The batch format every data source produces and the policy consumes.

Keys (B samples, V camera views in `model.views` order, K-step action chunks):
    images            uint8  [B, V, H, W, 3]
    instruction       list of B strings
    state             float  [B, state_dim]
    actions           float  [B, K, action_dim]        (training only)
    trajectory_id     int64  [B]                       episode index in the dataset
    base_index        int64  [B]                       frame index inside the episode
    teacher_features  float  [B, V, D_t]               (distillation only, joined from the cache
                                                        by (trajectory_id, base_index))
"""

from __future__ import annotations

from typing import TypedDict

import torch


class Batch(TypedDict, total=False):
    images: torch.Tensor
    instruction: list[str]
    state: torch.Tensor
    actions: torch.Tensor
    trajectory_id: torch.Tensor
    base_index: torch.Tensor
    teacher_features: torch.Tensor
