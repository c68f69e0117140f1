"""The vision tower's grid-derived inputs, precomputed once per grid (harness.models.vision_inputs),
are what the tower would have built itself: a prefill with them equals one without, bit for bit,
in both Qwen-VL families, and the tower really reads them (a wrong value changes its output)."""

import numpy as np
import pytest
import torch
from helpers import build_backbone

PRECOMPUTED = ("image_position_ids", "image_interp_indices", "image_interp_weights", "image_cu_seqlens")


@pytest.fixture(scope="module", params=["tiny", "tiny-qwen35"])
def backbone(request):
    return build_backbone(request.param)[1].eval()


def _inputs(bb, batch):
    images = np.random.default_rng(batch).integers(0, 256, (batch, len(bb.cfg.views), 64, 64, 3), dtype=np.uint8)
    return bb.encode(images, ["pick up the red cube"] * batch)


@pytest.mark.parametrize("batch", [1, 5])
def test_precomputed_inputs_equal_the_towers_own(backbone, batch):
    inputs = _inputs(backbone, batch)
    assert set(PRECOMPUTED) <= set(inputs)
    derived = {k: v for k, v in inputs.items() if k not in PRECOMPUTED}
    with torch.no_grad():
        got, want = backbone(inputs), backbone(derived)
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("name", ["image_position_ids", "image_interp_weights"])
def test_the_tower_reads_the_precomputed_inputs(backbone, name):
    inputs = _inputs(backbone, 2)
    wrong = {**inputs, name: torch.zeros_like(inputs[name])}
    with torch.no_grad():
        assert not torch.equal(backbone(inputs)[-1], backbone(wrong)[-1])


def test_one_computation_per_grid_and_a_bounded_memo(backbone):
    vi = backbone.vision_inputs
    grid = _inputs(backbone, 3)["image_grid_thw"]
    first, again = vi(grid), vi(grid.clone())
    assert all(first[k] is again[k] for k in PRECOMPUTED)  # memoised by the grid's values
    first.pop("image_position_ids")  # a caller's dict is its own: the memo keeps its entry
    assert "image_position_ids" in vi(grid)
    for n in range(1, vi.size + 5):
        vi(grid[:1].expand(n, 3))
    assert len(vi._cache) == vi.size


def test_a_tower_without_a_patch_grid_gets_nothing():
    _, bb = build_backbone("tiny-internvl")
    images = np.zeros((1, len(bb.cfg.views), bb.cfg.image_size, bb.cfg.image_size, 3), np.uint8)
    assert not set(PRECOMPUTED) & set(bb.encode(images, ["go"]))
