"""Which samples each optimizer step sees: a pure function of (seed, step).

The sample stream is a sequence of seeded permutations of the dataset, one per epoch. Global
step s takes positions [s*B, (s+1)*B) of that stream. Because nothing else is involved, the
data-loader position of a checkpoint is just its step, and resume replays nothing.
Per-sample flow noise and flow time are also drawn from (seed, stream position), so the
result does not depend on how a global batch is split across processes or micro-batches.
"""

from __future__ import annotations

from functools import lru_cache

import torch

from harness.config_schema import HeadConfig
from harness.models.action_head import sample_tau


class StepSampler:
    def __init__(self, num_samples: int, batch_size: int, seed: int):
        if num_samples < 1:
            raise ValueError("the training dataset is empty")
        self.n, self.batch_size, self.seed = num_samples, batch_size, seed

    @lru_cache(maxsize=4)  # noqa: B019 - a few epochs' permutations, owned by this sampler
    def _perm(self, epoch: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        return torch.randperm(self.n, generator=g)

    def positions(self, step: int) -> range:
        return range(step * self.batch_size, (step + 1) * self.batch_size)

    def index(self, position: int) -> int:
        return int(self._perm(position // self.n)[position % self.n])

    def micro_batches(self, step: int, rank: int, world: int, accumulation: int) -> list[list[int]]:
        """Stream positions of this rank's micro-batches for `step` (equal sizes)."""
        pos = list(self.positions(step))
        per = self.batch_size // (world * accumulation)
        return [pos[(m * world + rank) * per:(m * world + rank + 1) * per] for m in range(accumulation)]


def flow_draws(head: HeadConfig, seed: int, positions: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """(noise [n, K, A], tau [n]) for stream positions, each from its own seeded generator."""
    noise, tau = [], []
    for p in positions:
        g = torch.Generator().manual_seed((seed + 1) * 2_654_435_761 + p)
        noise.append(torch.randn((head.chunk, head.action_dim), generator=g))
        tau.append(sample_tau(head, 1, g, "cpu"))
    return torch.stack(noise), torch.cat(tau)
