import numpy as np
import pytest
import torch
from helpers import build_backbone, build_policy, make_batch

from harness.config import load_config
from harness.models.action_head import flow_interpolant, sample_tau
from harness.models.backbone import VLBackbone, save_random_backbone
from harness.models.policy import QwenGR00T


def test_flow_interpolant_is_paper_convention():
    a, eps = torch.full((2, 3), 2.0), torch.full((2, 3), -1.0)
    tau = torch.tensor([0.0, 1.0])
    x = flow_interpolant(a, eps, tau)
    assert torch.equal(x[0], a[0]) and torch.equal(x[1], eps[1])  # tau=0 data, tau=1 noise
    x = flow_interpolant(a, eps, torch.tensor([0.25, 0.25]))
    assert torch.allclose(x, 0.25 * eps + 0.75 * a)


def test_euler_integration_with_the_true_velocity_recovers_the_actions(monkeypatch):
    """With the exact velocity (x_tau - a) / tau, 4 Euler steps from tau=1 land on a."""
    cfg, policy = build_policy("tiny", ["align.weight=0"])
    batch = make_batch(cfg)
    target = batch["actions"]
    monkeypatch.setattr(policy.head, "velocities",
                        lambda state, ctx, mask, steps: lambda x, i: (x - target) / (1.0 - i / steps))
    out = policy.predict_action(batch["images"], batch["instruction"], batch["state"])
    torch.testing.assert_close(out, target, atol=1e-5, rtol=1e-5)


def _gr00t_tau_mean(alpha=1.5, beta=1.0, s=0.999, n=200_000):
    """GR00T's formula, drawn independently with numpy: t = (s - Beta(alpha, beta)) / s, tau = 1 - t."""
    t = (s - np.random.default_rng(1).beta(alpha, beta, n)) / s
    return float(np.mean(1 - t))


@pytest.mark.parametrize("sampling, mean", [("uniform", 0.5), ("beta", _gr00t_tau_mean())])
def test_time_sampling(sampling, mean):
    cfg = load_config("tiny", overrides=[f"model.head.time_sampling={sampling}"])
    tau = sample_tau(cfg.model.head, 20000, torch.Generator().manual_seed(0), "cpu")
    assert 0 <= tau.min() and tau.max() <= 1
    assert tau.mean().item() == pytest.approx(mean, abs=0.01)
    if sampling == "beta":  # the noise side is favoured: E[tau] ~ 0.60, not 0.40 (a mirrored Beta)
        assert tau.mean().item() == pytest.approx(0.60, abs=0.01)
    again = sample_tau(cfg.model.head, 20000, torch.Generator().manual_seed(0), "cpu")
    assert torch.equal(tau, again)


def test_predict_action_runs_backbone_once_and_head_per_step(monkeypatch):
    cfg, policy = build_policy("tiny", ["model.head.flow_steps=4"])
    policy.eval()
    calls = {"backbone": 0, "head": 0}
    policy.backbone.register_forward_hook(lambda *a: calls.__setitem__("backbone", calls["backbone"] + 1))
    velocities = policy.head.velocities

    def counted(*args):
        velocity = velocities(*args)

        def step(x, i):
            calls["head"] += 1
            return velocity(x, i)
        return step

    monkeypatch.setattr(policy.head, "velocities", counted)
    batch = make_batch(cfg)
    out = policy.predict_action(batch["images"], batch["instruction"], batch["state"])
    assert out.shape == (3, cfg.model.head.chunk, cfg.model.head.action_dim)
    assert calls == {"backbone": 1, "head": 4}
    policy.predict_action(batch["images"], batch["instruction"], batch["state"], steps=7)
    assert calls == {"backbone": 2, "head": 11}


@pytest.mark.slow
def test_tiny_student_overfits_a_few_pairs():
    torch.manual_seed(0)
    # its own chunk of 8: 300 steps fit 4 x 8 random actions tenfold, not the preset's 4 x 16
    cfg, policy = build_policy("tiny", ["align.weight=0", "model.head.chunk=8"])
    batch = make_batch(cfg, batch_size=4, instructions=["pick", "stack it", "place the can", "lift"])
    batch.pop("teacher_features")

    def sampled_error():
        policy.eval()
        pred = policy.predict_action(batch["images"], batch["instruction"], batch["state"],
                                     generator=torch.Generator().manual_seed(1))
        policy.train()
        return (pred - batch["actions"]).pow(2).mean().item()

    before = sampled_error()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        loss = policy(batch, gen)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = sampled_error()
    assert after < before / 10, (before, after)


def test_backbone_weights_folder_round_trip(family_preset, tmp_path):
    """save_pretrained -> from_pretrained(local_dir) gives identical hidden states."""
    cfg = load_config(family_preset)
    folder = save_random_backbone(cfg.model.backbone.family, "tiny", tmp_path / "bb", image_size=64, seed=3)
    _, model_cls = __import__("harness.models.architectures", fromlist=["family"]).family(
        cfg.model.backbone.family).classes()
    original = model_cls.from_pretrained(str(folder)).eval()
    loaded = VLBackbone.build(load_config(family_preset, overrides=[f"model.backbone.weights={folder}"]).model).eval()
    batch = make_batch(cfg)
    inputs = loaded.encode(batch["images"], batch["instruction"])
    with torch.no_grad():
        ref = original.model(**inputs, output_hidden_states=True, use_cache=False).hidden_states
        got = loaded(inputs)
    assert len(ref) == len(got) == loaded.num_layers + 1
    for r, g in zip(ref, got, strict=True):
        assert torch.equal(r, g)


def test_policy_save_and_from_pretrained_identical_outputs(family_preset, tmp_path):
    cfg, policy = build_policy(family_preset)
    policy.eval()
    folder = policy.save_pretrained(tmp_path / "policy")
    loaded = QwenGR00T.from_pretrained(folder)
    assert loaded.projector is not None
    batch = make_batch(cfg)
    args = (batch["images"], batch["instruction"], batch["state"])
    a = policy.predict_action(*args, generator=torch.Generator().manual_seed(5))
    b = loaded.predict_action(*args, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)
    la = policy(batch, generator=torch.Generator().manual_seed(2))
    lb = loaded(batch, generator=torch.Generator().manual_seed(2))
    assert torch.equal(la["loss"], lb["loss"])


def test_frozen_vision_gets_no_gradient():
    cfg, bb = build_backbone("tiny", ["model.backbone.freeze_vision=true"])
    assert not any(p.requires_grad for p in bb.vlm.visual.parameters())
    assert all(p.requires_grad for p in bb.vlm.language_model.parameters())


def test_padded_chunk_steps_are_left_out_of_the_action_loss():
    cfg, policy = build_policy("tiny", ["align.weight=0"])
    batch = make_batch(cfg)
    batch.pop("teacher_features")
    pad = torch.zeros(3, cfg.model.head.chunk, dtype=torch.bool)
    pad[:, -3:] = True
    batch["action_is_pad"] = pad
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    a = policy(batch, g())["action_loss"]
    batch["actions"] = batch["actions"].clone()
    batch["actions"][:, -3:] = 100.0  # whatever sits in padded steps does not matter
    b = policy(batch, g())["action_loss"]
    assert torch.equal(a, b)
    batch["actions"][:, 0] = 100.0
    assert policy(batch, g())["action_loss"] > a


def test_action_loss_reductions_differ_by_chunk_times_action_dim():
    """'mean' (GR00T practice, the default lambda=0.5 is balanced against) vs Eq. (1)'s literal squared norm."""
    losses = {}
    for reduction in ("mean", "squared_norm"):
        cfg, policy = build_policy("tiny", ["align.weight=0", f"model.head.action_loss={reduction}"])
        batch = make_batch(cfg, 3)
        torch.manual_seed(0)
        losses[reduction] = policy(batch, torch.Generator().manual_seed(3))["action_loss"].item()
    h = cfg.model.head
    assert losses["squared_norm"] == pytest.approx(losses["mean"] * h.chunk * h.action_dim, rel=1e-4)
