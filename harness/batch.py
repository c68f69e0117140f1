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
    flow_noise        float  [B, K, action_dim]        (optional) training noise eps per sample
    flow_tau          float  [B]                       (optional) training flow time per sample
    action_is_pad     bool   [B, K]                    (optional) chunk steps past the episode end,
                                                        left out of the action loss

A dataset yields one sample at a time with the same keys minus the batch dimension
(`instruction` a string, ids plain ints); `collate` stacks them.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np
import torch


class Batch(TypedDict, total=False):
    images: torch.Tensor
    instruction: list[str]
    state: torch.Tensor
    actions: torch.Tensor
    trajectory_id: torch.Tensor
    base_index: torch.Tensor
    teacher_features: torch.Tensor
    flow_noise: torch.Tensor
    flow_tau: torch.Tensor
    action_is_pad: torch.Tensor


def collate(samples: list[dict]) -> Batch:
    out: dict = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        if key == "instruction":
            out[key] = list(values)
        elif torch.is_tensor(values[0]):
            out[key] = torch.stack(values)
        elif isinstance(values[0], np.ndarray):
            stacked = np.stack(values)
            # float64 from normalisation statistics becomes the float32 the model trains in
            out[key] = torch.from_numpy(stacked.astype(np.float32) if stacked.dtype == np.float64 else stacked)
        else:
            out[key] = torch.as_tensor(values)
    return out  # type: ignore[return-value]
