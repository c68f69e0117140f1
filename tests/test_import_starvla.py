"""`thaw import starvla` on a tiny run folder written here in StarVLA's QwenGR00T layout."""

import json

import pytest
import torch
import yaml

from harness.cli import main
from harness.config import load_config
from harness.models.architectures import family
from harness.models.backbone import VLBackbone, save_random_backbone
from tests.helpers import make_batch

HEAD_FIRST = "action_model.model.timestep_encoder.timestep_embedder.linear_1.weight"


def gr00t_head_state(d=32, action_dim=7, state_dim=9, context=64):
    """GR00T N1.5's head keys as StarVLA's FlowmatchingActionHead registers them (one DiT block)."""
    keys = {
        HEAD_FIRST: (d, 256), "action_model.model.timestep_encoder.timestep_embedder.linear_2.weight": (d, d),
        "action_model.model.transformer_blocks.0.norm1.linear.weight": (2 * d, d),
        "action_model.model.transformer_blocks.0.attn1.to_q.weight": (d, d),
        "action_model.model.transformer_blocks.0.attn1.to_k.weight": (d, context),
        "action_model.model.transformer_blocks.0.attn1.to_v.weight": (d, context),
        "action_model.model.transformer_blocks.0.attn1.to_out.0.weight": (d, d),
        "action_model.model.transformer_blocks.0.ff.net.0.proj.weight": (4 * d, d),
        "action_model.model.transformer_blocks.0.ff.net.2.weight": (d, 4 * d),
        "action_model.model.proj_out_1.weight": (2 * d, d), "action_model.model.proj_out_2.weight": (d, d),
        "action_model.state_encoder.layer1.weight": (d, state_dim),
        "action_model.action_encoder.layer1.weight": (d, action_dim),
        "action_model.action_decoder.layer2.weight": (action_dim, d),
        "action_model.future_tokens.weight": (32, d), "action_model.position_embedding.weight": (1024, d),
    }
    g = torch.Generator().manual_seed(1)
    return {k: torch.randn(shape, generator=g) for k, shape in keys.items()}


@pytest.fixture(scope="module")
def starvla_run(tmp_path_factory):
    """A StarVLA run folder: config.yaml, dataset_statistics.json, checkpoints/steps_20_pytorch_model.pt.

    The VLM weights differ from the base folder's (fine-tuned), so a converter that loaded the base
    weights instead would fail the equality test."""
    root = tmp_path_factory.mktemp("starvla")
    base = save_random_backbone("qwen3_vl", "tiny", root / "base_vlm")
    _, model_cls = family("qwen3_vl").classes()
    source = model_cls.from_pretrained(str(base)).eval()
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in source.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    state = {"qwen_vl_interface.model." + k: v.clone() for k, v in source.state_dict().items()}
    state.update(gr00t_head_state(context=source.config.text_config.hidden_size))
    run = root / "run"
    (run / "checkpoints").mkdir(parents=True)
    torch.save(state, run / "checkpoints" / "steps_10_pytorch_model.pt")
    torch.save(state, run / "checkpoints" / "steps_20_pytorch_model.pt")
    (run / "config.yaml").write_text(yaml.safe_dump({"framework": {
        "name": "QwenGR00T", "qwenvl": {"base_vlm": str(base)},
        "action_model": {"action_model_type": "DiT-B", "action_dim": 7, "state_dim": 9,
                         "future_action_window_size": 7, "num_inference_timesteps": 4}}}))
    stats = {"mean": [0.0] * 7, "std": [1.0] * 7, "min": [-1.0] * 7, "max": [1.0] * 7,
             "q01": [-0.9] * 7, "q99": [0.9] * 7, "mask": [True] * 6 + [False]}
    (run / "dataset_statistics.json").write_text(json.dumps({"franka": {"action": stats, "state": stats}}))
    return run, base, source, state


def test_whole_policy_import_names_the_first_head_key_that_does_not_map(starvla_run, tmp_path, capsys):
    run, *_ = starvla_run
    assert main(["import", "starvla", str(run), "--out", str(tmp_path / "policy")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"'{HEAD_FIRST}' does not map" in err[0] and "--backbone-only" in err[0], err
    assert not (tmp_path / "policy").exists()


def test_backbone_import_loads_with_the_checkpoint_weights_and_gives_its_hidden_states(starvla_run, tmp_path):
    run, _, source, state = starvla_run
    out = tmp_path / "backbone"
    assert main(["import", "starvla", str(run), "--out", str(out), "--backbone-only"]) == 0
    meta = json.loads((out / "starvla_import.json").read_text())
    assert meta["source"] == "released" and meta["step"] == 20  # the newest steps_<N> file

    cfg = load_config("tiny", overrides=[f"model.backbone.weights={out}"])
    imported = VLBackbone.build(cfg.model).eval()
    names = {k: v for k, v in imported.vlm.state_dict().items()}
    # every tensor of the checkpoint's VLM, by its transformers name below the base model
    for key, value in state.items():
        if key.startswith("qwen_vl_interface.model.model."):
            assert torch.equal(names[key[len("qwen_vl_interface.model.model."):]], value), key

    reference = VLBackbone.from_hf(source, imported.tokenizer, cfg.model).eval()
    batch = make_batch(cfg, batch_size=2)
    inputs = imported.encode(batch["images"], batch["instruction"])
    with torch.no_grad():
        got, want = imported(inputs), reference(inputs)
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_the_weights_file_itself_and_safetensors_are_accepted(starvla_run, tmp_path):
    from safetensors.torch import save_file

    run, _, _, state = starvla_run
    assert main(["import", "starvla", str(run / "checkpoints" / "steps_10_pytorch_model.pt"),
                 "--out", str(tmp_path / "a"), "--backbone-only"]) == 0
    assert json.loads((tmp_path / "a" / "starvla_import.json").read_text())["step"] == 10
    st = tmp_path / "st"
    (st / "checkpoints").mkdir(parents=True)
    for name in ("config.yaml", "dataset_statistics.json"):
        (st / name).write_bytes((run / name).read_bytes())
    save_file({k: v.contiguous() for k, v in state.items()}, str(st / "checkpoints" / "steps_5_pytorch_model.safetensors"))
    assert main(["import", "starvla", str(st), "--out", str(tmp_path / "b"), "--backbone-only"]) == 0
    from safetensors.torch import load_file
    assert load_file(str(tmp_path / "a" / "model.safetensors")).keys() == load_file(
        str(tmp_path / "b" / "model.safetensors")).keys()


def _variant(run, dest, state=None, config=None, stats=True):
    (dest / "checkpoints").mkdir(parents=True)
    torch.save(state if state is not None else torch.load(run / "checkpoints" / "steps_20_pytorch_model.pt"),
               dest / "checkpoints" / "steps_1_pytorch_model.pt")
    (dest / "config.yaml").write_text(config if config is not None else (run / "config.yaml").read_text())
    if stats:
        (dest / "dataset_statistics.json").write_bytes((run / "dataset_statistics.json").read_bytes())
    return dest


@pytest.mark.parametrize("case, needle", [
    ("missing", "does not exist"),
    ("no_weights", "no steps_<N>_pytorch_model"),
    ("other_framework", "QwenPI run"),
    ("no_stats", "no dataset_statistics.json"),
    ("stray_key", "'extra.weight' is neither backbone"),
    ("wrong_shape", "has shape"),
    ("missing_key", "the checkpoint lacks"),
    ("no_base_vlm", "pass --base-vlm"),
    ("not_a_state_dict", "no flat state dict"),
])
def test_bad_layouts_are_one_line(starvla_run, tmp_path, capsys, case, needle):
    run, _, _, state = starvla_run
    src = tmp_path / "run"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    if case == "missing":
        src = tmp_path / "nowhere"
    elif case == "no_weights":
        (src / "checkpoints").mkdir(parents=True)
    elif case == "other_framework":
        cfg["framework"]["name"] = "QwenPI"
        _variant(run, src, config=yaml.safe_dump(cfg))
    elif case == "no_stats":
        _variant(run, src, stats=False)
    elif case == "stray_key":
        _variant(run, src, state={**state, "extra.weight": torch.zeros(1)})
    elif case == "wrong_shape":
        key = next(k for k in state if k.endswith("q_proj.weight"))
        _variant(run, src, state={**state, key: torch.zeros(3, 3)})
    elif case == "missing_key":
        key = next(k for k in state if k.endswith("q_proj.weight"))
        _variant(run, src, state={k: v for k, v in state.items() if k != key})
    elif case == "no_base_vlm":
        cfg["framework"]["qwenvl"]["base_vlm"] = str(tmp_path / "no_vlm")
        _variant(run, src, config=yaml.safe_dump(cfg))
    elif case == "not_a_state_dict":
        _variant(run, src, state={"qwen_vl_interface.model.x": [1, 2]})
    capsys.readouterr()
    assert main(["import", "starvla", str(src), "--out", str(tmp_path / "out"), "--backbone-only"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "out").exists()
