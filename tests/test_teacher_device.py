"""Teachers on the requested device: the teacher's modules and every input it reads go there; the
features come back on the CPU as float32 for the cache writer. CPU plumbing here; the CUDA checks
are `gpu`-marked and skip, in one line, where torch sees no CUDA device."""

import pytest
import torch

from harness.teachers.registry import load_teacher
from harness.teachers.tiny import save_tiny_teacher

VIEWS = ("agentview", "wrist")


def _batch(n=2, size=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"images": torch.randint(0, 256, (n, len(VIEWS), size, size, 3), dtype=torch.uint8, generator=g),
            "actions": torch.randn(n, 4, 7, generator=g), "state": torch.randn(n, 7, generator=g),  # vjepa2-ac reads them
            "instruction": ["pick up the cube"] * n}


@pytest.mark.parametrize("name, layer", [("cosmos3-nano", 1), ("fast-wam", 2), ("vjepa2-ac", None)])
def test_teacher_to_device_moves_modules_and_inputs(tmp_path, name, layer):
    save_tiny_teacher(name, tmp_path / name, image_size=64)
    teacher = load_teacher(name, tmp_path / name, VIEWS, layer=layer)
    before = teacher.features(_batch())
    assert teacher.to("cpu") is teacher and teacher.device == torch.device("cpu")
    after = teacher.features(_batch())
    assert after.device.type == "cpu" and after.dtype == torch.float32
    torch.testing.assert_close(before, after)


def _cuda():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device: torch.cuda.is_available() is False here")


@pytest.mark.gpu
@pytest.mark.parametrize("name, layer", [("cosmos3-nano", 1), ("fast-wam", 2), ("vjepa2-ac", None)])
def test_cache_features_on_cuda_equal_cpu_within_bf16_tolerance(tmp_path, name, layer):
    _cuda()
    save_tiny_teacher(name, tmp_path / name, image_size=64)
    cpu = load_teacher(name, tmp_path / name, VIEWS, layer=layer).features(_batch())
    gpu = load_teacher(name, tmp_path / name, VIEWS, layer=layer).to("cuda", torch.bfloat16).features(_batch())
    assert gpu.device.type == "cpu"
    torch.testing.assert_close(gpu, cpu, rtol=5e-2, atol=5e-2)


@pytest.mark.gpu
def test_a_training_step_under_bf16_autocast_on_cuda(tmp_path):
    _cuda()
    from helpers import SyntheticDataset

    from harness.config import load_config
    from harness.train import train

    cfg = load_config("tiny", overrides=["align.weight=0", "train.steps=2", "train.batch_size=4",
                                         "train.per_device_batch=4", "train.precision=bf16", "train.device=cuda",
                                         "track.wandb=disabled"])
    summary = train(cfg, tmp_path, SyntheticDataset(cfg), progress=False)
    assert summary["steps"] == 2 and summary["ranks"][0]["device"].startswith("cuda")
