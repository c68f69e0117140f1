"""Loading a saved policy without a random init: same policy, about 1x its weights in memory."""

import json
from pathlib import Path

import pytest
import torch
from helpers import build_policy, make_batch
from safetensors.torch import save_file
from torch import nn

from harness.config import from_dict
from harness.config_schema import AlignConfig, ModelConfig
from harness.errors import ThawError
from harness.io import load_safetensors
from harness.models.meta import assign_saved, parameters_on_meta, weight_bytes
from harness.models.policy import QwenGR00T, _backbone_from_folder
from harness.train.memory import allocation_peak


def _load_with_random_init(folder: Path) -> QwenGR00T:
    """The load this replaces: build the random-weight policy, then copy the state dict into it."""
    meta = json.loads((folder / "policy.json").read_text())
    cfg = from_dict(ModelConfig, meta["model"], "model")
    align = from_dict(AlignConfig, meta["align"], "align") if meta.get("align") else None
    policy = QwenGR00T(_backbone_from_folder(folder / "backbone", cfg), cfg, align)
    policy.load_state_dict(load_safetensors(folder / "model.safetensors"), strict=True)
    return policy.eval()


def _assert_same_policy(a: QwenGR00T, b: QwenGR00T, cfg) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]), k
    ba, bb = dict(a.named_buffers()), dict(b.named_buffers())  # non-persistent ones included (inv_freq)
    assert ba.keys() == bb.keys()
    for k in ba:
        assert ba[k].dtype == bb[k].dtype and torch.equal(ba[k], bb[k]), k
    assert [p.requires_grad for p in a.parameters()] == [p.requires_grad for p in b.parameters()]
    batch = make_batch(cfg)
    args = (batch["images"], batch["instruction"], batch["state"])
    assert torch.equal(a.predict_action(*args, generator=torch.Generator().manual_seed(5)),
                       b.predict_action(*args, generator=torch.Generator().manual_seed(5)))


def test_meta_load_equals_the_random_init_load(family_preset, tmp_path):
    cfg, policy = build_policy(family_preset, ["model.backbone.freeze_vision=true"])
    folder = policy.eval().save_pretrained(tmp_path / "policy")
    loaded = QwenGR00T.from_pretrained(folder)
    assert not any(t.is_meta for t in [*loaded.parameters(), *loaded.buffers()])
    _assert_same_policy(_load_with_random_init(folder), loaded, cfg)


def test_meta_load_of_the_gr00t_n15_head_equals_the_random_init_load(tmp_path):
    cfg, policy = build_policy("tiny", ["model.head.kind=gr00t_n15"])
    folder = policy.eval().save_pretrained(tmp_path / "policy")
    _assert_same_policy(_load_with_random_init(folder), QwenGR00T.from_pretrained(folder), cfg)


def test_float32_masters_load_in_the_deployment_dtype_as_before(tmp_path):
    """A checkpoint's float32 weights under a bfloat16 model.backbone.dtype convert on read, as the copy did."""
    cfg, _ = build_policy("tiny", ["model.backbone.dtype=bfloat16"])
    torch.manual_seed(0)
    folder = QwenGR00T.build(cfg.model, cfg.align, dtype="float32").eval().save_pretrained(tmp_path / "policy")
    loaded = QwenGR00T.from_pretrained(folder)
    assert next(loaded.backbone.parameters()).dtype == torch.bfloat16
    _assert_same_policy(_load_with_random_init(folder), loaded, cfg)


def test_load_peak_is_about_the_weights_not_twice(tmp_path):
    cfg, policy = build_policy("tiny")
    folder = policy.eval().save_pretrained(tmp_path / "policy")
    del policy
    loaded, peak = allocation_peak(lambda: QwenGR00T.from_pretrained(folder))
    weights = weight_bytes(loaded)
    del loaded
    _, old_peak = allocation_peak(lambda: _load_with_random_init(folder))
    assert peak < 1.1 * weights, peak / weights
    assert old_peak > 1.9 * weights, old_peak / weights  # the measure sees the copy the old load held


class _Tied(nn.Module):
    def __init__(self):
        super().__init__()
        self.embed = nn.Embedding(7, 4)
        self.out = nn.Linear(4, 7, bias=False)
        self.out.weight = self.embed.weight


@pytest.mark.parametrize("saved", [["embed.weight"], ["embed.weight", "out.weight"]])
def test_tied_weights_stay_one_parameter(tmp_path, saved):
    weight = torch.randn(7, 4)
    save_file({k: weight.clone() for k in saved}, str(tmp_path / "m.safetensors"))
    with parameters_on_meta():
        model = _Tied()
    assert model.embed.weight.is_meta
    assign_saved(model, tmp_path / "m.safetensors")
    assert model.out.weight is model.embed.weight
    assert torch.equal(model.embed.weight, weight)


def test_a_file_missing_a_key_is_refused(tmp_path):
    save_file({"weight": torch.zeros(3, 2)}, str(tmp_path / "m.safetensors"))
    with parameters_on_meta():
        model = nn.Linear(2, 3)
    with pytest.raises(ThawError, match=r"do not fit this model \(Missing key\(s\) in state_dict: \"bias\""):
        assign_saved(model, tmp_path / "m.safetensors")
