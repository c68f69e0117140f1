import torch
from helpers import build_policy, make_batch

from harness.cli import main
from harness.models.export import export_policy
from harness.models.policy import QwenGR00T


def test_distilled_and_baseline_export_to_the_same_parameters(family_preset, tmp_path):
    cfg, distilled = build_policy(family_preset, ["align.weight=0.5"], seed=0)
    _, baseline = build_policy(family_preset, ["align.weight=0"], seed=1)
    assert distilled.projector is not None and baseline.projector is None
    export_policy(distilled.save_pretrained(tmp_path / "d_ckpt"), tmp_path / "d")
    export_policy(baseline.save_pretrained(tmp_path / "b_ckpt"), tmp_path / "b")
    d, b = QwenGR00T.from_pretrained(tmp_path / "d"), QwenGR00T.from_pretrained(tmp_path / "b")
    assert d.projector is None and b.projector is None
    sd_d, sd_b = d.state_dict(), b.state_dict()
    assert list(sd_d) == list(sd_b)
    assert all(sd_d[k].shape == sd_b[k].shape and sd_d[k].dtype == sd_b[k].dtype for k in sd_d)
    assert sum(v.numel() for v in sd_d.values()) == sum(v.numel() for v in sd_b.values())
    assert not all(torch.equal(sd_d[k], sd_b[k]) for k in sd_d)  # different seeds, different weights

    # same weights -> same outputs: load the distilled export into the baseline
    b.load_state_dict(sd_d, strict=True)
    batch = make_batch(cfg)
    args = (batch["images"], batch["instruction"], batch["state"])
    torch.testing.assert_close(d.predict_action(*args, generator=torch.Generator().manual_seed(0)),
                               b.predict_action(*args, generator=torch.Generator().manual_seed(0)), rtol=0, atol=0)


def test_export_keeps_the_trained_outputs(tmp_path):
    cfg, distilled = build_policy("tiny")
    distilled.eval()
    distilled.save_pretrained(tmp_path / "trained")
    deployed = QwenGR00T.from_pretrained(export_policy(tmp_path / "trained", tmp_path / "deploy")).eval()
    batch = make_batch(cfg)
    args = (batch["images"], batch["instruction"], batch["state"])
    assert deployed.projector is None
    assert torch.equal(distilled.predict_action(*args, generator=torch.Generator().manual_seed(0)),
                       deployed.predict_action(*args, generator=torch.Generator().manual_seed(0)))


def test_cli_init_and_export(tmp_path, capsys):
    assert main(["init", "--preset", "tiny", "--out", str(tmp_path / "ckpt")]) == 0
    assert main(["export", str(tmp_path / "ckpt"), str(tmp_path / "deploy")]) == 0
    assert "projector" not in "".join(QwenGR00T.from_pretrained(tmp_path / "deploy").state_dict())
    assert any(k.startswith("projector.") for k in QwenGR00T.from_pretrained(tmp_path / "ckpt").state_dict())
