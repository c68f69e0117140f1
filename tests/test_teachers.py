"""Teacher adapters on real `transformers` classes with tiny random configs saved by the tests."""

import pytest
import torch

from harness.errors import ThawError
from harness.models.backbone import save_random_backbone
from harness.teachers.qwen_vl import QwenVLReasonerTeacher

VIEWS = ("agentview", "wrist")


def _images(B=3, V=2, S=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (B, V, S, S, 3), dtype=torch.uint8, generator=g)


@pytest.fixture(scope="module")
def qwen_dir(tmp_path_factory):
    return save_random_backbone("qwen3_vl", "tiny", tmp_path_factory.mktemp("qwen") / "reasoner", seed=3)


def test_qwen_reasoner_pools_layer_image_tokens_per_view(qwen_dir):
    from transformers import Qwen3VLForConditionalGeneration

    teacher = QwenVLReasonerTeacher.from_pretrained(qwen_dir, VIEWS, layer=2)
    images = _images()
    batch = {"images": images, "instruction": ["pick the cube", "", "stack the red block on the green one"]}
    feats = teacher.features(batch)
    assert feats.shape == (3, 2, 64) and teacher.info.dim == 64
    assert torch.equal(feats, teacher.features(batch))  # deterministic, bit for bit
    assert not torch.allclose(feats[:, 0], feats[:, 1])  # views are pooled separately

    # by hand: an independently loaded model, layer-2 hidden states, positions from the known layout
    # [start, img * n, end] per view, then text; right padding
    model = Qwen3VLForConditionalGeneration.from_pretrained(str(qwen_dir)).model.eval()
    inputs = teacher.backbone.encode(images, batch["instruction"])
    with torch.no_grad():
        hs = model(**inputs, output_hidden_states=True, use_cache=False).hidden_states[2]
    n = (64 // 16) ** 2 // 4  # 64x64 frame, 16 px patches, 2x2 merge -> 4 tokens per view
    for b in range(3):
        for v, first in enumerate((1, n + 3)):
            torch.testing.assert_close(feats[b, v], hs[b, first:first + n].mean(0), rtol=1e-5, atol=1e-6)


def test_qwen_reasoner_image_features_ignore_the_instruction(qwen_dir):
    teacher = QwenVLReasonerTeacher.from_pretrained(qwen_dir, VIEWS, layer="final")
    images = _images(B=1)
    a = teacher.features({"images": images, "instruction": ["open the drawer"]})
    b = teacher.features({"images": images, "instruction": ["x"]})
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)  # causal LM, images first


def test_qwen_reasoner_layer_out_of_range_is_one_clear_error(qwen_dir):
    with pytest.raises(ThawError, match="teacher.layer=24 is out of range.*4 layers"):
        QwenVLReasonerTeacher.from_pretrained(qwen_dir, VIEWS, layer=24)
