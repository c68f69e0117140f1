"""Held-out validation: which frames are held out, and the sampled-action error on them.

Trajectories (not frames) are held out, so a validation frame never has a training neighbour
from the same episode. The split and the scored frames are functions of the seed alone.
"""

from __future__ import annotations

import numpy as np
import torch

from harness.batch import collate


def trajectory_ids(dataset) -> np.ndarray:
    """Trajectory id of every sample (cheap when the dataset can say it without loading frames)."""
    if hasattr(dataset, "trajectory_ids"):
        return np.asarray(dataset.trajectory_ids())
    return np.array([int(dataset[i]["trajectory_id"]) for i in range(len(dataset))])


def split(dataset, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train indices, validation indices); validation holds round(fraction * trajectories), at least 1."""
    every = np.arange(len(dataset))
    if fraction <= 0:
        return every, every[:0]
    traj = trajectory_ids(dataset)
    unique = np.unique(traj)
    if len(unique) < 2:
        raise ValueError("train.val_fraction > 0 needs at least 2 trajectories in the dataset")
    n_val = min(max(1, round(fraction * len(unique))), len(unique) - 1)
    held = np.random.default_rng(seed + 17).choice(unique, size=n_val, replace=False)
    is_val = np.isin(traj, held)
    return every[~is_val], every[is_val]


class Subset:
    """A view of some of a dataset's samples, in the given order."""

    def __init__(self, dataset, indices: np.ndarray):
        self.dataset, self.indices = dataset, np.asarray(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict:
        return self.dataset[int(self.indices[i])]


@torch.no_grad()
def sampled_action_error(policy, dataset, indices: np.ndarray, batch_size: int, seed: int) -> float:
    """Mean squared error of sampled action chunks against the demonstrations (padded steps skipped)."""
    was_training = policy.training
    policy.eval()
    total, count = 0.0, 0.0
    for start in range(0, len(indices), batch_size):
        batch = collate([dataset[int(i)] for i in indices[start:start + batch_size]])
        g = torch.Generator().manual_seed(seed + start)
        pred = policy.predict_action(batch["images"], batch["instruction"], batch["state"], generator=g).cpu()
        err = (pred - batch["actions"].float()).pow(2)
        keep = (~batch["action_is_pad"]).unsqueeze(-1).float() if "action_is_pad" in batch else torch.ones_like(err[..., :1])
        total += float((err * keep).sum())
        count += float(keep.sum()) * err.shape[-1]
    policy.train(was_training)
    return total / max(count, 1.0)
