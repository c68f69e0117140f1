"""Teacher adapters on real `transformers` classes with tiny random configs saved by the tests."""

import numpy as np
import pytest
import torch

from harness.errors import ThawError
from harness.models.backbone import save_random_backbone
from harness.teachers.qwen_vl import QwenVLReasonerTeacher
from harness.teachers.vjepa2 import IMAGENET_MEAN, IMAGENET_STD, VJEPA2Teacher

VIEWS = ("agentview", "wrist")


def _images(B=3, V=2, S=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (B, V, S, S, 3), dtype=torch.uint8, generator=g)


@pytest.fixture(scope="module")
def qwen_dir(tmp_path_factory):
    return save_random_backbone("qwen3_vl", "tiny", tmp_path_factory.mktemp("qwen") / "reasoner", seed=3)


@pytest.fixture(scope="module")
def vjepa_dir(tmp_path_factory):
    from transformers import VJEPA2Config, VJEPA2Model

    torch.manual_seed(0)
    cfg = VJEPA2Config(crop_size=64, frames_per_clip=4, patch_size=16, tubelet_size=2, hidden_size=32,
                       num_attention_heads=2, num_hidden_layers=2, mlp_ratio=2.0, pred_hidden_size=24,
                       pred_num_attention_heads=2, pred_num_hidden_layers=2, num_pooler_layers=1)
    out = tmp_path_factory.mktemp("vjepa") / "vjepa2"
    VJEPA2Model(cfg).save_pretrained(str(out))
    return out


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


def test_vjepa2_reads_predictor_pre_projection_hidden(vjepa_dir):
    from transformers import VJEPA2Model

    teacher = VJEPA2Teacher.from_pretrained(vjepa_dir, clip_frames=4)
    g = torch.Generator().manual_seed(1)
    clip = torch.randint(0, 256, (2, 2, 4, 64, 64, 3), dtype=torch.uint8, generator=g)
    batch = {"images": clip[:, :, -1], "clip": clip}
    feats = teacher.features(batch)
    assert feats.shape == (2, 2, 24) and teacher.info.dim == 24
    assert torch.equal(feats, teacher.features(batch))

    # by hand: proj is affine, so proj(mean of pre-projection tokens) = mean of the model's own
    # projected predictor output over the same (last-tubelet) tokens
    model = VJEPA2Model.from_pretrained(str(vjepa_dir)).eval()
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    video = ((clip.float() / 255).movedim(-1, -3) - mean) / std  # [B, V, T, 3, H, W]
    with torch.no_grad():
        for v in range(2):
            out = model(pixel_values_videos=video[:, v]).predictor_output.last_hidden_state
            present = out[:, -16:]  # 4x4 patch grid of the last tubelet
            torch.testing.assert_close(model.predictor.proj(feats[:, v]), present.mean(1), rtol=1e-4, atol=1e-5)


def test_vjepa2_refuses_frames_of_another_size_and_missing_clip(vjepa_dir):
    teacher = VJEPA2Teacher.from_pretrained(vjepa_dir, clip_frames=1)
    with pytest.raises(ThawError, match="crop_size is 64"):
        teacher.features({"images": _images(S=32)})
    assert teacher.features({"images": _images(B=1)}).shape == (1, 2, 24)
    with pytest.raises(ThawError, match="reads 'clip'"):
        VJEPA2Teacher.from_pretrained(vjepa_dir, clip_frames=4).features({"images": _images(B=1)})
    assert np.isfinite(teacher.features({"images": _images(B=1)}).numpy()).all()
