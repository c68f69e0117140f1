"""The batched inference path computes what the per-image / per-row / per-step path computes.

- pixels: the family's transformers image processor (built from a tiny config saved to disk and
  loaded back) against `BatchedPixels`, bit for bit, at the native size, sizes the processor
  resizes, and a non-square view;
- multimodal RoPE positions: transformers' own `get_rope_index` against `mrope_position_ids`;
- flow head: the per-step `forward` loop against `integrate`.
"""

import numpy as np
import pytest
import torch
from helpers import build_backbone

from harness.config import load_config
from harness.models.action_head import FlowActionHead
from harness.models.architectures import build_hf_config, family
from harness.models.pixels import BatchedPixels
from harness.models.tokenizer import PAD_TOKEN, build_byte_tokenizer, special_ids


@pytest.mark.parametrize("name", ["qwen3_vl", "qwen3_5", "internvl"])
def test_batched_pixels_equal_the_processor_bit_for_bit(name, tmp_path):
    fam = family(name)
    tok = build_byte_tokenizer([PAD_TOKEN, *fam.special_tokens])
    build_hf_config(name, "tiny", special_ids(tok, fam.special_tokens), 64).save_pretrained(str(tmp_path))
    config_cls, _ = fam.classes()
    processor = fam.image_processor(config_cls.from_pretrained(str(tmp_path)), (0.48, 0.46, 0.41), (0.27, 0.26, 0.28))
    pixels = BatchedPixels(processor, fam.patch_grid)
    rng = np.random.default_rng(0)
    # 64: as configured; 70 and 48: the processor resizes (PIL bicubic); 64 x 96: not square
    for h, w in ((64, 64), (70, 70), (48, 48), (64, 96)):
        images = rng.integers(0, 256, (5, h, w, 3), dtype=np.uint8)
        want = processor(images=list(images), return_tensors="pt")
        got = pixels(torch.from_numpy(images))
        keys = ("pixel_values", "image_grid_thw") if fam.patch_grid else ("pixel_values",)
        assert set(got) == set(keys)
        for key in keys:
            assert got[key].dtype == want[key].dtype and torch.equal(got[key], want[key]), (name, h, w, key)


def test_batched_pixels_refuse_what_they_cannot_batch():
    _, bb = build_backbone("tiny")
    with pytest.raises(ValueError, match="uint8 RGB"):
        bb.pixels(np.zeros((2, 64, 64, 4), np.uint8))


@pytest.mark.parametrize("preset", ["tiny", "tiny-qwen35"])
@pytest.mark.parametrize("side", ["left", "right"])
def test_mrope_positions_equal_transformers_get_rope_index(preset, side):
    cfg, bb = build_backbone(preset, [f"model.padding_side={side}"])
    bb.eval()
    V = len(cfg.model.views)
    images = np.random.default_rng(1).integers(0, 256, (3, V, 64, 96, 3), dtype=np.uint8)  # h != w grids
    inputs = bb.encode(images, ["a", "pick up the red cube and put it in the bin", ""])
    want, _ = bb.vlm.get_rope_index(inputs["input_ids"], inputs["mm_token_type_ids"],
                                    image_grid_thw=inputs["image_grid_thw"], attention_mask=inputs["attention_mask"])
    assert torch.equal(inputs["position_ids"], want)
    with torch.no_grad():  # and the model given them computes what it computes on its own
        without = {k: v for k, v in inputs.items() if k != "position_ids"}
        torch.testing.assert_close(bb(inputs)[-1], bb(without)[-1], rtol=0, atol=0)


def test_flow_integration_equals_the_per_step_forward_loop():
    cfg = load_config("tiny").model.head
    torch.manual_seed(0)
    head = FlowActionHead(cfg, 64).eval()
    for block in head.blocks:  # adaLN-zero starts at 0; give the time modulation weight so it counts
        torch.nn.init.normal_(block.ada[1].weight, std=0.2)
        torch.nn.init.normal_(block.ada[1].bias, std=0.2)
    B, L = 4, 20
    context = head.encode_context(torch.randn(B, L, 64))
    mask = torch.ones(B, L, dtype=torch.long)
    mask[1, :7] = 0  # left padding
    mask[3, 15:] = 0  # right padding
    state, noise = torch.randn(B, cfg.state_dim), torch.randn(B, cfg.chunk, cfg.action_dim)
    for steps in (1, 3, 4):
        with torch.no_grad():
            want, dt = noise.clone(), 1.0 / steps
            for i in range(steps):  # the loop predict_action ran before the head integrated itself
                want = want - dt * head(want, torch.full((B,), 1.0 - i * dt), state, context, mask)
            got = head.integrate(noise.clone(), state, context, mask, steps)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        assert not torch.equal(got, noise)
