"""Small builders shared by the tests: tiny configs, batches and models."""

from pathlib import Path

import torch

from harness.config import load_config
from harness.models.backbone import VLBackbone
from harness.models.policy import QwenGR00T

TINY_PRESETS = {"qwen3_vl": "tiny", "qwen3_5": "tiny-qwen35", "internvl": "tiny-internvl"}



def make_batch(cfg, batch_size=3, seed=0, instructions=None):
    """A batch in the harness format with random images/state/actions."""
    g = torch.Generator().manual_seed(seed)
    V, S, h = len(cfg.model.views), cfg.model.image_size, cfg.model.head
    instructions = instructions or ["pick up the cube", "a", "stack the red block on the green block"][:batch_size]
    batch = {
        "images": torch.randint(0, 256, (batch_size, V, S, S, 3), dtype=torch.uint8, generator=g),
        "instruction": list(instructions),
        "state": torch.randn(batch_size, h.state_dim, generator=g),
        "actions": torch.randn(batch_size, h.chunk, h.action_dim, generator=g).clamp(-1, 1),
        "trajectory_id": torch.arange(batch_size),
        "base_index": torch.zeros(batch_size, dtype=torch.long),
    }
    if cfg.align.teacher_dim:
        batch["teacher_features"] = torch.randn(batch_size, V, cfg.align.teacher_dim, generator=g)
    return batch


def build_policy(preset="tiny", overrides=(), seed=0):
    cfg = load_config(preset, overrides=list(overrides))
    torch.manual_seed(seed)
    return cfg, QwenGR00T.build(cfg.model, cfg.align)


def build_backbone(preset="tiny", overrides=()):
    cfg = load_config(preset, overrides=list(overrides))
    torch.manual_seed(0)
    return cfg, VLBackbone.build(cfg.model)


class SyntheticDataset:
    """Fixed random samples in the dataset format (a stand-in where the sim is not needed)."""

    def __init__(self, cfg, n=16, seed=0, episode_len=4):
        g = torch.Generator().manual_seed(seed)
        V, S, h = len(cfg.model.views), cfg.model.image_size, cfg.model.head
        words = ["pick up the cube", "stack the blocks", "place the can in the bin"]
        self.samples = [
            {
                "images": torch.randint(0, 256, (V, S, S, 3), dtype=torch.uint8, generator=g),
                "instruction": words[i % len(words)],
                "state": torch.randn(h.state_dim, generator=g),
                "actions": torch.randn(h.chunk, h.action_dim, generator=g).clamp(-1, 1),
                "trajectory_id": i // episode_len,
                "base_index": i % episode_len,
            }
            for i in range(n)
        ]
        # what a dataset reader provides: the identity of what it reads (teacher caches record it)
        self.fingerprint = f"synthetic-{len(cfg.model.views)}x{S}-n{n}-seed{seed}-len{episode_len}"

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return dict(self.samples[i])


def benchmark_python(benchmark: str) -> Path:
    """The python of a benchmark's own environment (THAW_<NAME>_PYTHON, else where `thaw env`
    puts it); the calling test is skipped, saying how to make one, when there is none."""
    import os

    import pytest

    from harness.eval.external import default_client_python

    var = f"THAW_{benchmark.split('-')[0].upper()}_PYTHON"
    python = Path(os.environ.get(var) or default_client_python(benchmark))
    if not python.exists():
        pytest.skip(f"no {benchmark} environment at {python}: create it with `thaw env {benchmark}` (or set {var})")
    return python
