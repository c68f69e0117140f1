"""The V-JEPA 2-AC teacher: the action-conditioned predictor in the released checkpoint's layout, on a
tiny random encoder + predictor that the test saves in that layout."""

import pytest
import torch
import torch.nn.functional as F

from harness.errors import ThawError
from harness.teachers.registry import load_teacher
from harness.teachers.tiny import save_tiny_teacher
from harness.teachers.vjepa2 import IMAGENET_MEAN, IMAGENET_STD, VJEPA2Teacher, check_declared_dim
from harness.teachers.vjepa2_ac import block_causal_mask, load_predictor, rotate

VIEWS = ("agentview", "wrist")
WIDTH = 96  # 16 heads of 6 dims: the published head count at the narrowest width 3-D rotary positions allow


@pytest.fixture(scope="module")
def ac_dir(tmp_path_factory):
    return save_tiny_teacher("vjepa2-ac", tmp_path_factory.mktemp("vjepa2ac") / "w", image_size=64, dim=WIDTH)


def _batch(B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"images": torch.randint(0, 256, (B, 2, 64, 64, 3), dtype=torch.uint8, generator=g),
            "actions": torch.randn(B, 4, 7, generator=g), "state": torch.randn(B, 7, generator=g),
            "instruction": [""] * B}


def test_the_checkpoint_is_in_the_released_layout_and_gives_d_t(ac_dir):
    ckpt = torch.load(ac_dir / "vjepa2-ac.pt", weights_only=True)
    block = ["norm1.weight", "norm1.bias", "attn.qkv.weight", "attn.qkv.bias", "attn.proj.weight", "attn.proj.bias",
             "norm2.weight", "norm2.bias", "mlp.fc1.weight", "mlp.fc1.bias", "mlp.fc2.weight", "mlp.fc2.bias"]
    names = [f"{m}.{p}" for m in ("predictor_embed", "action_encoder", "state_encoder", "extrinsics_encoder",
                                  "predictor_norm", "predictor_proj") for p in ("weight", "bias")]
    names += [f"predictor_blocks.{i}.{k}" for i in range(2) for k in block]
    assert sorted(ckpt["predictor"]) == sorted(f"module.{n}" for n in names)
    assert ckpt["predictor"]["module.predictor_embed.weight"].shape == (WIDTH, 32)
    teacher = load_teacher("vjepa2-ac", ac_dir, VIEWS)
    assert teacher.info.dim == WIDTH and teacher.predictor.predictor_blocks[0].attn.num_heads == 16
    assert teacher.info.reads == ("actions", "state") and teacher.info.layer == "predictor_norm"


def test_features_are_the_predictors_pre_projection_hidden_of_the_present_frame(ac_dir):
    from transformers import VJEPA2Model

    teacher = load_teacher("vjepa2-ac", ac_dir, VIEWS)
    batch = _batch()
    feats = teacher.features(batch)
    assert feats.shape == (2, 2, WIDTH) and torch.equal(feats, teacher.features(batch))
    assert not torch.allclose(feats[:, 0], feats[:, 1])  # views pooled separately
    # the predictor reads the action and the state
    assert not torch.allclose(feats, teacher.features({**batch, "actions": batch["actions"] + 1}))
    assert not torch.allclose(feats, teacher.features({**batch, "state": batch["state"] + 1}))
    # only the first action of the chunk is the present step's
    later = batch["actions"].clone()
    later[:, 1:] += 5
    torch.testing.assert_close(feats, teacher.features({**batch, "actions": later}))

    # by hand: each frame repeated into a tubelet, encoder tokens layer-normalised, the predictor's
    # projected output; predictor_proj is affine, so proj(mean of hidden) = mean of the output
    encoder = VJEPA2Model.from_pretrained(str(ac_dir)).eval()
    predictor = load_predictor(ac_dir)
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)
    with torch.no_grad():
        for v in range(2):
            frame = ((batch["images"][:, v].float() / 255).movedim(-1, 1) - mean) / std
            tokens = encoder(pixel_values_videos=torch.stack([frame, frame], 1), skip_predictor=True).last_hidden_state
            out = predictor(F.layer_norm(tokens, (32,)), batch["actions"][:, :1], batch["state"][:, None], 4, 4)
            torch.testing.assert_close(predictor.predictor_proj(feats[:, v]), out.mean(1), rtol=1e-4, atol=1e-5)


def test_attention_is_block_causal_over_steps(ac_dir):
    predictor = load_predictor(ac_dir)
    g = torch.Generator().manual_seed(2)
    tokens, actions, states = torch.randn(1, 2 * 16, 32, generator=g), torch.randn(1, 2, 7, generator=g), \
        torch.randn(1, 2, 7, generator=g)
    with torch.no_grad():
        out = predictor.hidden(tokens, actions, states, 4, 4)
        future = tokens.clone()
        future[:, 16:] += 1
        changed = predictor.hidden(future, actions + torch.tensor([0.0, 1.0]).view(1, 2, 1), states, 4, 4)
        torch.testing.assert_close(changed[:, :16], out[:, :16])  # step 0 never sees step 1
        past = predictor.hidden(tokens, actions + torch.tensor([1.0, 0.0]).view(1, 2, 1), states, 4, 4)
    assert not torch.allclose(past[:, 16:], out[:, 16:])  # step 1 sees step 0's action
    assert block_causal_mask(2, 3).tolist() == [[True] * 3 + [False] * 3] * 3 + [[True] * 6] * 3


def test_rotary_positions_are_relative():
    g = torch.Generator().manual_seed(3)
    q, k = torch.randn(5, 8, generator=g), torch.randn(5, 8, generator=g)
    p = torch.arange(5.0)
    r = torch.tensor([4.0, 0.0, 2.0, 1.0, 3.0])
    dots = (rotate(q, p) * rotate(k, r)).sum(-1)
    torch.testing.assert_close((rotate(q, p + 7) * rotate(k, r + 7)).sum(-1), dots, rtol=1e-5, atol=1e-5)
    assert not torch.allclose((rotate(q, p) * rotate(k, p)).sum(-1), dots)


def test_a_checkpoint_off_the_layout_is_one_clear_error(ac_dir, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(ac_dir, bad)
    ckpt = torch.load(bad / "vjepa2-ac.pt", weights_only=True)
    del ckpt["predictor"]["module.predictor_blocks.1.mlp.fc2.bias"]
    torch.save(ckpt, bad / "vjepa2-ac.pt")
    with pytest.raises(ThawError, match=r"does not match the V-JEPA 2-AC predictor layout: missing \['predictor_bl"):
        load_predictor(bad)
    (bad / "vjepa2-ac.pt").unlink()
    with pytest.raises(ThawError, match="has no \\*.pt file"):
        load_predictor(bad)


def test_bad_settings_and_inputs_are_one_clear_error(ac_dir):
    with pytest.raises(ThawError, match="clip_frames=4.*set clip_frames: 1"):
        VJEPA2Teacher.from_pretrained(ac_dir, clip_frames=4)
    with pytest.raises(ThawError, match="predictor_norm or a block 1..2"):
        VJEPA2Teacher.from_pretrained(ac_dir, layer=3)
    teacher = VJEPA2Teacher.from_pretrained(ac_dir, layer=1)
    assert teacher.features(_batch()).shape == (2, 2, WIDTH)
    with pytest.raises(ThawError, match="reads 7-D actions and 7-D states, the samples give 7-D actions and 8-D"):
        teacher.features({**_batch(), "state": torch.zeros(2, 8)})
    with pytest.raises(ThawError, match="reads 'state'"):
        teacher.features({k: v for k, v in _batch().items() if k != "state"})


def test_a_declared_d_t_other_than_the_checkpoints_fails_at_plan_time(ac_dir, tmp_path):
    check_declared_dim(ac_dir, WIDTH, "cell teacher=vjepa2-ac")
    check_declared_dim(tmp_path / "absent", 1024, "cell teacher=vjepa2-ac")  # not there yet: the cache stage says so
    with pytest.raises(ThawError, match=f"cell teacher=vjepa2-ac: align.teacher_dim=1024 but the vjepa2-ac "
                                        f"checkpoint in .* is {WIDTH} wide"):
        check_declared_dim(ac_dir, 1024, "cell teacher=vjepa2-ac")


def test_planning_a_spec_that_declares_another_d_t_fails_in_one_line(ac_dir, tmp_path):
    import yaml

    from sweeps.cells import plan_cells
    from sweeps.spec import load_spec, resolve_spec_path

    body = yaml.safe_load(resolve_spec_path("paper-teacher").read_text())  # declares the paper's D_t 1024
    body["teachers"]["vjepa2-ac"]["weights"] = str(ac_dir)
    path = tmp_path / "teacher.yaml"
    path.write_text(yaml.safe_dump(body))
    with pytest.raises(ThawError, match=f"cell teacher=vjepa2-ac: align.teacher_dim=1024 but .* is {WIDTH} wide") as exc:
        plan_cells(load_spec(path))
    assert "\n" not in str(exc.value)
