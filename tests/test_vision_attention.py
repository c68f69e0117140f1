"""The one-call vision attention (harness.models.vision_attention) computes what transformers'
image-by-image loop computes: the backbone's vision tower and whole prefill against the
unmodified model with the same weights, at batch 1 and batched, forward and backward, and
images of different sizes (which keep transformers' own path)."""

import copy

import numpy as np
import pytest
import torch
from helpers import build_backbone

from harness.models.architectures import family


def _unmodified(bb):
    """transformers' own model with `bb`'s weights: built from its config, never patched."""
    _, model_cls = family(bb.cfg.backbone.family).classes()
    model = model_cls._from_config(copy.deepcopy(bb.hf_config))
    model.model.load_state_dict(bb.vlm.state_dict(), strict=True)
    return model.model.eval()


@pytest.fixture(scope="module", params=["tiny", "tiny-qwen35"])
def pair(request):
    """(patched backbone, unmodified base model with the same weights)."""
    _, bb = build_backbone(request.param)
    return bb.eval(), _unmodified(bb)


def _inputs(bb, batch, seed=0):
    images = np.random.default_rng(seed).integers(0, 256, (batch, len(bb.cfg.views), 64, 64, 3), dtype=np.uint8)
    return bb.encode(images, ["pick up the red cube"] * batch)


def test_only_the_backbone_is_patched(pair):
    bb, ref = pair
    patched = [m for m in bb.vlm.modules() if getattr(m, "_equal_images_batched", False)]
    assert len(patched) == len(bb.vlm.visual.blocks)
    assert not any(getattr(m, "_equal_images_batched", False) for m in ref.modules())


@pytest.mark.parametrize("batch", [1, 5])
def test_one_call_vision_attention_equals_the_per_image_loop(pair, batch):
    bb, ref = pair
    inputs = _inputs(bb, batch, seed=batch)
    with torch.no_grad():
        got = bb.vlm.visual(inputs["pixel_values"], grid_thw=inputs["image_grid_thw"])
        want = ref.visual(inputs["pixel_values"], grid_thw=inputs["image_grid_thw"])
        hidden = bb(inputs)
        ref_hidden = ref(**inputs, output_hidden_states=True, use_cache=False, return_dict=True).hidden_states
    # bit for bit: each (image, head) is attended on its own either way
    assert torch.equal(got.last_hidden_state, want.last_hidden_state)
    assert torch.equal(got.pooler_output, want.pooler_output)
    assert len(hidden) == len(ref_hidden)
    for a, b in zip(hidden, ref_hidden, strict=True):
        assert torch.equal(a, b)


def test_one_call_vision_attention_backward_equals_the_loop(pair):
    bb, ref = pair
    inputs = _inputs(bb, 3)
    for model in (bb.vlm, ref):
        model.zero_grad()
        model.train()
        try:
            model.visual(inputs["pixel_values"], grid_thw=inputs["image_grid_thw"]).pooler_output.square().sum().backward()
        finally:
            model.eval()
    grads = {n: p.grad for n, p in ref.visual.named_parameters()}
    for name, p in bb.vlm.visual.named_parameters():
        torch.testing.assert_close(p.grad, grads[name], rtol=1e-5, atol=1e-6)


def test_images_of_different_sizes_keep_transformers_path(pair):
    bb, ref = pair
    rng = np.random.default_rng(1)
    small = bb.pixels(torch.from_numpy(rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)))
    large = bb.pixels(torch.from_numpy(rng.integers(0, 256, (1, 96, 96, 3), dtype=np.uint8)))
    pixels = torch.cat([small["pixel_values"], large["pixel_values"]])
    grid = torch.cat([small["image_grid_thw"], large["image_grid_thw"]])
    with torch.no_grad():
        got = bb.vlm.visual(pixels, grid_thw=grid).last_hidden_state
        want = ref.visual(pixels, grid_thw=grid).last_hidden_state
    assert torch.equal(got, want)


def test_a_patched_backbone_is_freed_by_reference_counting_alone():
    """The class-swap patch holds no reference back to its module: dropping the last reference frees
    the patched modules at once (a bound-method patch would keep each alive in a reference cycle,
    with its weights, until the cyclic collector ran)."""
    import gc
    import weakref

    _, bb = build_backbone("tiny")
    attention = [m for m in bb.vlm.modules() if getattr(m, "_equal_images_batched", False)]
    assert attention and type(attention[0]).__module__ == "transformers.models.qwen3_vl.modeling_qwen3_vl"
    patched = [weakref.ref(m) for m in attention]
    del attention
    gc.disable()
    try:
        del bb
        assert all(ref() is None for ref in patched)
    finally:
        gc.enable()
