"""`thaw bench memory`: students counted on the meta device, activation estimates checked against
what autograd really keeps."""

import dataclasses

import pytest
import torch

from harness.config import load_config
from harness.models.policy import QwenGR00T
from harness.train import memory


def test_meta_student_has_the_real_parameters_and_no_storage():
    cfg = load_config("tiny")
    meta = memory.meta_student(cfg)
    real = QwenGR00T.build(cfg.model, cfg.align)
    assert [(n, p.shape) for n, p in meta.named_parameters()] == [(n, p.shape) for n, p in real.named_parameters()]
    assert {p.device.type for p in meta.parameters()} == {"meta"}


def test_paper_4b_budget_under_fsdp_is_a_quarter_of_ddp_on_four_gpus():
    b = memory.budgets(load_config("paper-qwen3vl-4b"), gpus=4, coef=dict.fromkeys(memory.KINDS, 1.0))
    assert 4.5e9 < b["params"] < 5.0e9  # Qwen3-VL-4B + the 16-layer GR00T head + projector
    rows = {(r.strategy, r.precision): r for r in b["rows"]}
    ddp, fsdp = rows["ddp", "bf16"], rows["fsdp", "bf16"]
    assert ddp.masters + ddp.grads + ddp.adam == pytest.approx(16 * b["params"])  # the 16 B/param
    assert fsdp.masters + fsdp.grads + fsdp.adam == pytest.approx((ddp.masters + ddp.grads + ddp.adam) / 4)
    assert ddp.total > memory.CARDS["A100-80GB"] and rows["fsdp", "bf16"].activations_ckpt < fsdp.activations


@pytest.mark.parametrize("preset", ["tiny", "tiny-qwen35", "tiny-internvl"])
def test_activation_estimate_scales_to_other_shapes(preset):
    """Coefficients measured at batch 2 and 64 px predict what autograd keeps at batch 4 and 96 px."""
    torch.set_num_threads(1)
    cfg = load_config(preset)
    coef = memory.activation_coefficients(cfg, batch=2)
    bigger = dataclasses.replace(cfg, model=dataclasses.replace(memory.tiny_of(cfg).model, image_size=96))
    estimate = memory.estimated_activations(memory.meta_student(bigger), bigger, coef, batch=4, dtype_bytes=4)
    measured = sum(memory.measured_activations(bigger, 4).values())
    assert 0.75 < estimate / measured < 1.25, (estimate, measured)


def test_bench_memory_prints_every_strategy_and_the_cards(capsys):
    from harness.cli import main as thaw

    assert thaw(["bench", "memory", "--preset", "tiny", "--gpus", "2"]) == 0
    out = capsys.readouterr().out
    assert "A100" in out and "5090" in out and "1.86 GB" in out
    assert [line.split()[:3] for line in out.splitlines() if line.split()[:1] in (["ddp"], ["fsdp"])] == [
        ["ddp", "fp32", "2"], ["ddp", "bf16", "2"], ["fsdp", "fp32", "2"], ["fsdp", "bf16", "2"]]
