"""Fast-WAM's text conditioning: the instruction through the folder's umT5 text encoder when it has one;
without one, a zero text token, and the cache's fingerprint and `thaw cache info` say so."""

import numpy as np
import pytest
import torch

from harness.cli import main
from harness.teachers.extract import build_cache

pytest.importorskip("diffusers")
from harness.teachers.fast_wam import NO_TEXT, TEXT_TOKENS, FastWAMTeacher  # noqa: E402
from harness.teachers.tiny import save_tiny_teacher  # noqa: E402

VIEWS = ("agentview", "wrist")


def _images(B=2, seed=0):
    return torch.randint(0, 256, (B, 2, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(seed))


def test_the_instruction_is_encoded_by_the_text_encoder(tmp_path):
    save_tiny_teacher("fast-wam", tmp_path / "fw", text_encoder=True)
    teacher = FastWAMTeacher.from_pretrained(tmp_path / "fw", layer=2)
    assert teacher.info.text == f"UMT5EncoderModel, {TEXT_TOKENS} tokens"
    images = _images()
    batch = {"images": images, "instruction": ["pick up the red cube", "open the drawer"]}
    feats = teacher.features(batch)
    assert torch.equal(feats, teacher.features(batch))
    other = teacher.features({"images": images, "instruction": ["open the drawer", "open the drawer"]})
    assert not torch.allclose(feats[0], other[0]) and torch.equal(feats[1], other[1])

    # by hand: the Wan pipelines' prompt encoding (512 tokens, zeros past each prompt's length) into block 2
    tok = teacher.tokenizer(batch["instruction"], padding="max_length", max_length=TEXT_TOKENS, truncation=True,
                            return_tensors="pt")
    assert tok.attention_mask.sum(1).tolist() == [5, 3]
    with torch.no_grad():
        text = teacher.text_encoder(tok.input_ids, tok.attention_mask).last_hidden_state
        text = torch.stack([torch.cat([t[:n], t.new_zeros(TEXT_TOKENS - n, t.shape[1])])
                            for t, n in zip(text, (5, 3), strict=True)])
        got = []
        hook = teacher.transformer.blocks[1].register_forward_hook(lambda m, a, o: got.append(o))
        teacher.transformer(hidden_states=teacher.latents(images[:, 1]), timestep=torch.zeros(2, dtype=torch.long),
                            encoder_hidden_states=text)
        hook.remove()
    torch.testing.assert_close(feats[:, 1], got[0].mean(1), rtol=1e-5, atol=1e-6)


def test_without_a_text_encoder_the_cache_says_zero_token(tmp_path, capsys):
    save_tiny_teacher("fast-wam", tmp_path / "fw")
    teacher = FastWAMTeacher.from_pretrained(tmp_path / "fw", layer=2)
    assert teacher.info.text == NO_TEXT
    images = _images(B=4).numpy()
    data = [{"images": images[i], "trajectory_id": 0, "base_index": i, "instruction": "open the drawer"}
            for i in range(4)]
    build_cache(tmp_path / "c", teacher, data, VIEWS, dataset="synthetic", dataset_version="1", progress=False)
    capsys.readouterr()
    assert main(["cache", "info", str(tmp_path / "c")]) == 0
    assert f'"text": "{NO_TEXT}"' in capsys.readouterr().out
    # the zero token: the instruction changes nothing
    a = teacher.features({"images": torch.from_numpy(images[:1]), "instruction": ["x"]})
    np.testing.assert_array_equal(a, teacher.features({"images": torch.from_numpy(images[:1]),
                                                       "instruction": ["open the drawer"]}))
