import math

import pytest
import torch
from helpers import build_policy, make_batch

from harness.models.align import Projector, alignment_loss


def test_alignment_loss_matches_hand_computation():
    projected = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[3.0, 4.0], [-1.0, 0.0]]], requires_grad=True)
    teacher = torch.tensor([[[1.0, 1.0], [0.0, 2.0]], [[4.0, 3.0], [1.0, 0.0]]], requires_grad=True)
    # cosines: 1/sqrt2, 1, 24/25, -1  -> mean(1 - cos)
    expected = ((1 - 1 / math.sqrt(2)) + 0 + (1 - 24 / 25) + 2) / 4
    loss = alignment_loss(projected, teacher)
    assert loss.item() == pytest.approx(expected, abs=1e-6)
    loss.backward()
    assert teacher.grad is None  # stop-gradient on the teacher side
    assert projected.grad is not None and projected.grad.abs().sum() > 0


def test_projector_is_two_layers_sized_from_dims():
    proj = Projector(64, 32)
    linears = [m for m in proj.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(64, 64), (64, 32)]
    assert [(m.in_features, m.out_features) for m in Projector(16, 96).modules() if isinstance(m, torch.nn.Linear)] \
        == [(16, 96), (96, 96)]
    assert Projector(16, 96, hidden=8).net[0].out_features == 8


def test_total_loss_and_gradients_when_distilling():
    cfg, policy = build_policy("tiny", ["align.weight=0.5"])
    batch = make_batch(cfg)
    batch["teacher_features"].requires_grad_(True)
    out = policy(batch, generator=torch.Generator().manual_seed(0))
    assert out["loss"].item() == pytest.approx(out["action_loss"].item() + 0.5 * out["align_loss"].item(), rel=1e-6)
    out["align_loss"].backward()
    assert batch["teacher_features"].grad is None
    proj_grad = sum(p.grad.abs().sum() for p in policy.projector.parameters())
    backbone_grads = [p.grad for p in policy.backbone.parameters() if p.grad is not None]
    assert proj_grad > 0
    assert backbone_grads and sum(g.abs().sum() for g in backbone_grads) > 0
    # the alignment term alone must not touch the action head
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in policy.head.parameters())


def test_align_loss_reaches_the_vision_tower():
    cfg, policy = build_policy("tiny", ["align.weight=0.5"])
    out = policy(make_batch(cfg))
    out["align_loss"].backward()
    vision = policy.backbone.vlm.visual
    assert sum(p.grad.abs().sum() for p in vision.parameters() if p.grad is not None) > 0


def test_lambda_zero_is_a_true_baseline():
    cfg, policy = build_policy("tiny", ["align.weight=0"])
    assert policy.projector is None
    assert not any(k.startswith("projector") for k in policy.state_dict())
    batch = make_batch(cfg)
    batch.pop("teacher_features")  # a baseline needs no cache
    out = policy(batch)
    assert set(out) == {"loss", "action_loss"}


def test_aligned_layer_depth_fraction_is_used():
    cfg, policy = build_policy("tiny", ["align.layer=1/2"])
    assert policy.align_layer == 2  # half of 4 layers
    _, final = build_policy("tiny", ["align.layer=final"])
    assert final.align_layer == 4
    batch = make_batch(cfg)
    torch.manual_seed(0)
    a = policy(batch, generator=torch.Generator().manual_seed(0))["align_loss"]
    final.load_state_dict(policy.state_dict())
    b = final(batch, generator=torch.Generator().manual_seed(0))["align_loss"]
    assert not torch.allclose(a, b)  # a different layer gives a different feature


def test_distilling_without_teacher_features_is_a_clear_error():
    cfg, policy = build_policy("tiny")
    batch = make_batch(cfg)
    batch.pop("teacher_features")
    with pytest.raises(ValueError, match="no teacher_features"):
        policy(batch)


def test_training_loss_is_action_loss_plus_lambda_times_one_minus_cosine():
    """The loss the trainer minimizes, rebuilt from parts computed here: the same weights without a
    projector give the action loss (same flow draws), and the alignment term is 1 - cos by hand
    over each view's image tokens; at two lambdas the loss moves by exactly lambda times it."""
    cfg, policy = build_policy("tiny", ["align.weight=0.5"])
    batch = make_batch(cfg)
    g = torch.Generator().manual_seed(3)
    batch["flow_noise"] = torch.randn(batch["actions"].shape, generator=g)
    batch["flow_tau"] = torch.rand(batch["actions"].shape[0], generator=g)
    state = {k: v for k, v in policy.state_dict().items() if not k.startswith("projector")}
    _, base = build_policy("tiny", ["align.weight=0"])
    base.load_state_dict(state, strict=True)
    action = base(batch)["loss"].item()
    with torch.no_grad():
        inputs = policy._inputs(batch["images"], batch["instruction"])
        hidden = policy.backbone(inputs)[policy.align_layer].float()
        masks = policy.backbone.view_masks(inputs["input_ids"])
        terms = []
        for b in range(hidden.shape[0]):
            for v in range(masks.shape[1]):
                pooled = hidden[b][masks[b, v]].mean(0)
                p, t = policy.projector(pooled), batch["teacher_features"][b, v]
                terms.append(1 - float(p @ t) / (float(p.norm()) * float(t.norm())))
    align = sum(terms) / len(terms)
    assert abs(align - 1) > 0.01  # cos is not 0, so 1 + cos (= 2 - align) would not match
    for weight in (0.5, 2.0):
        _, p = build_policy("tiny", [f"align.weight={weight}"])
        p.load_state_dict(policy.state_dict(), strict=True)
        out = p(batch)
        assert out["action_loss"].item() == pytest.approx(action, rel=1e-5)
        assert out["align_loss"].item() == pytest.approx(align, rel=1e-5)
        assert out["loss"].item() == pytest.approx(action + weight * align, rel=1e-5)
