import pytest
import torch
from helpers import build_backbone

from harness.models.spans import pool_views, view_token_masks


def test_view_masks_on_handmade_ids():
    I, S, E, P = 9, 7, 8, 0  # image, start, end, pad  # noqa: E741
    ids = torch.tensor([
        [S, I, I, E, S, I, I, E, 5, 6, P, P],  # right padded
        [P, P, S, I, I, E, S, I, I, E, 5, 6],  # left padded
    ])
    masks = view_token_masks(ids, I, 2)
    assert masks[0, 0].nonzero().flatten().tolist() == [1, 2]
    assert masks[0, 1].nonzero().flatten().tolist() == [5, 6]
    assert masks[1, 0].nonzero().flatten().tolist() == [3, 4]
    assert masks[1, 1].nonzero().flatten().tolist() == [7, 8]
    with pytest.raises(ValueError, match="expected one per view"):
        view_token_masks(ids, I, 3)


@pytest.mark.parametrize("padding", ["left", "right"])
def test_pooling_picks_each_views_image_tokens(family_preset, padding):
    cfg, bb = build_backbone(family_preset, [f"model.padding_side={padding}"])
    instructions = ["pick up the cube", "a", "stack the red block on the green block please"]
    images = torch.randint(0, 256, (3, 2, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    inputs = bb.encode(images, instructions)
    ids, attn = inputs["input_ids"], inputs["attention_mask"]
    n = bb.tokens_per_view(inputs.get("image_grid_thw"))[0] if "image_grid_thw" in inputs else int(
        bb.hf_config.image_seq_length)
    lengths = attn.sum(1)
    assert len(set(lengths.tolist())) == 3  # rows really differ in length
    masks = bb.view_masks(ids)
    L = ids.shape[1]
    for b in range(3):
        first = L - int(lengths[b]) if padding == "left" else 0
        for v in range(2):
            # layout built by encode: [start, image x n, end] per view, then the instruction
            expected = list(range(first + 1 + v * (n + 2), first + 1 + v * (n + 2) + n))
            assert masks[b, v].nonzero().flatten().tolist() == expected
            assert (ids[b, expected] == bb.image_token_id).all()
    assert not (masks[:, 0] & masks[:, 1]).any()
    assert int(masks.sum()) == int((ids == bb.image_token_id).sum())

    hidden = bb(inputs)[-1]
    pooled = pool_views(hidden, masks)
    for b in range(3):
        for v in range(2):
            manual = hidden[b, masks[b, v]].float().mean(0)
            torch.testing.assert_close(pooled[b, v], manual)


@pytest.mark.parametrize("padding", ["left", "right"])
def test_pooled_features_do_not_depend_on_batch_padding(family_preset, padding):
    """A sample's pooled view features are the same alone and inside a padded batch."""
    cfg, bb = build_backbone(family_preset, [f"model.padding_side={padding}"])
    bb.eval()
    images = torch.randint(0, 256, (2, 2, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        both = bb.encode(images, ["go", "a much longer instruction than the first one"])
        alone = bb.encode(images[:1], ["go"])
        pb = pool_views(bb(both)[-1], bb.view_masks(both["input_ids"]))[0]
        pa = pool_views(bb(alone)[-1], bb.view_masks(alone["input_ids"]))[0]
    torch.testing.assert_close(pb, pa, atol=1e-4, rtol=1e-4)
