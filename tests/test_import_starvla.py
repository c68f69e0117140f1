"""`thaw import starvla` on a tiny run folder written here in StarVLA's QwenGR00T layout.

The head's weights come from a reference GR00T N1.5 head assembled here from diffusers' own
blocks (the Attention, FeedForward, Timesteps and TimestepEmbedding modules StarVLA builds its DiT
from), so the checkpoint's key names and shapes are theirs, and the reference's sampler is an
independent computation of what the imported policy must predict."""

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml
from torch import nn

from harness.cli import main
from harness.config import load_config
from harness.models.architectures import family
from harness.models.backbone import VLBackbone, save_random_backbone
from tests.helpers import make_batch

diffusers = pytest.importorskip("diffusers")
from diffusers.models.attention import Attention, FeedForward  # noqa: E402
from diffusers.models.embeddings import TimestepEmbedding, Timesteps  # noqa: E402

WIDTH = 768  # DiT-B's token width (StarVLA fixes it per action_model_type)
ACTION_MODEL = {
    "action_model_type": "DiT-B", "hidden_size": 32, "add_pos_embed": True, "max_seq_len": 16, "action_dim": 7,
    "state_dim": 9, "action_horizon": 8, "noise_beta_alpha": 1.5, "noise_beta_beta": 1.0, "noise_s": 0.999,
    "num_timestep_buckets": 1000, "num_inference_timesteps": 4, "num_target_vision_tokens": 4,
    "diffusion_model_cfg": {"dropout": 0.2, "final_dropout": True, "interleave_self_attention": True,
                            "norm_type": "ada_norm", "num_layers": 2, "output_dim": 32, "positional_embeddings": None}}


# ---- a reference GR00T N1.5 head, as StarVLA lays it out -----------------------------------------

class RefAdaNorm(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.linear = nn.Linear(d, 2 * d)
        self.norm = nn.LayerNorm(d, 1e-5, elementwise_affine=False)

    def forward(self, x, temb):
        scale, shift = self.linear(F.silu(temb)).chunk(2, dim=1)
        return self.norm(x) * (1 + scale[:, None]) + shift[:, None]


class RefBlock(nn.Module):
    def __init__(self, d, cross_dim):
        super().__init__()
        self.norm1 = RefAdaNorm(d)
        self.attn1 = Attention(query_dim=d, heads=12, dim_head=64, dropout=0.2, bias=True,
                               cross_attention_dim=cross_dim, out_bias=True)
        self.norm3 = nn.LayerNorm(d, 1e-5, elementwise_affine=False)
        self.ff = FeedForward(d, dropout=0.2, activation_fn="gelu-approximate", final_dropout=True, bias=True)
        self.final_dropout = nn.Dropout(0.2)

    def forward(self, x, temb, context, mask):
        a = self.attn1(self.norm1(x, temb), encoder_hidden_states=context, attention_mask=mask)
        x = self.final_dropout(a) + x
        return self.ff(self.norm3(x)) + x


class RefTimestepEncoder(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.time_proj = Timesteps(num_channels=256, flip_sin_to_cos=True, downscale_freq_shift=1)
        self.timestep_embedder = TimestepEmbedding(in_channels=256, time_embed_dim=d)

    def forward(self, t):
        return self.timestep_embedder(self.time_proj(t))


class RefDiT(nn.Module):
    def __init__(self, d, cross_dim, layers, out):
        super().__init__()
        self.timestep_encoder = RefTimestepEncoder(d)
        self.transformer_blocks = nn.ModuleList(RefBlock(d, None if i % 2 else cross_dim) for i in range(layers))
        self.norm_out = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.proj_out_1 = nn.Linear(d, 2 * d)
        self.proj_out_2 = nn.Linear(d, out)

    def forward(self, x, context, t, mask):
        temb = self.timestep_encoder(t)
        for i, block in enumerate(self.transformer_blocks):
            x = block(x, temb, None, None) if i % 2 else block(x, temb, context, mask)
        shift, scale = self.proj_out_1(F.silu(temb)).chunk(2, dim=1)
        return self.proj_out_2(self.norm_out(x) * (1 + scale[:, None]) + shift[:, None])


class RefMLP(nn.Module):
    def __init__(self, n_in, hidden, n_out):
        super().__init__()
        self.layer1, self.layer2 = nn.Linear(n_in, hidden), nn.Linear(hidden, n_out)

    def forward(self, x):
        return self.layer2(F.relu(self.layer1(x)))


class RefActionEncoder(nn.Module):
    def __init__(self, a, d):
        super().__init__()
        self.layer1, self.layer2, self.layer3 = nn.Linear(a, d), nn.Linear(2 * d, d), nn.Linear(d, d)

    def forward(self, x, t):
        B, K, _ = x.shape
        tt = t[:, None].expand(B, K).float()
        half = self.layer3.out_features // 2
        freqs = torch.exp(-torch.arange(half, dtype=torch.float) * (torch.log(torch.tensor(10000.0)) / half))
        ang = tt[..., None] * freqs
        h = torch.cat([self.layer1(x), torch.sin(ang), torch.cos(ang)], dim=-1)
        h = self.layer2(h)
        return self.layer3(h * torch.sigmoid(h))


class RefHead(nn.Module):
    """GR00T N1.5's head with StarVLA's attribute names; GR00T's own loss and sampler."""

    def __init__(self, cross_dim, am=ACTION_MODEL):
        super().__init__()
        dmc = am["diffusion_model_cfg"]
        self.model = RefDiT(WIDTH, cross_dim, dmc["num_layers"], dmc["output_dim"])
        self.state_encoder = RefMLP(am["state_dim"], am["hidden_size"], WIDTH)
        self.action_encoder = RefActionEncoder(am["action_dim"], WIDTH)
        self.action_decoder = RefMLP(dmc["output_dim"], am["hidden_size"], am["action_dim"])
        self.future_tokens = nn.Embedding(am["num_target_vision_tokens"], WIDTH)
        self.position_embedding = nn.Embedding(am["max_seq_len"], WIDTH)

    def pred(self, x, t, vl, state, mask):
        feats = self.action_encoder(x, t) + self.position_embedding(torch.arange(x.shape[1]))[None]
        seq = torch.cat([self.state_encoder(state), self.future_tokens.weight[None].expand(len(x), -1, -1), feats], 1)
        return self.action_decoder(self.model(seq, vl, t, mask))[:, -x.shape[1]:]

    def loss(self, vl, actions, state, noise, t, mask):
        x = (1 - t[:, None, None]) * noise + t[:, None, None] * actions
        return ((self.pred(x, (t * 1000).long(), vl, state, mask) - (actions - noise)) ** 2).mean()

    def sample(self, vl, state, noise, mask, steps=4):
        x = noise
        for i in range(steps):
            x = x + (1 / steps) * self.pred(x, torch.full((len(x),), int(i / steps * 1000)), vl, state, mask)
        return x


def starvla_unnormalize(y, stats, lo="q01", hi="q99"):
    """StarVLA's rule (FrameworkTools.unnormalize_actions, without the LIBERO gripper threshold)."""
    mask = np.asarray(stats.get("mask", [True] * len(stats[lo])), bool)
    y = np.clip(y, -1, 1)
    low, high = np.asarray(stats[lo]), np.asarray(stats[hi])
    return np.where(mask, 0.5 * (y + 1) * (high - low) + low, y)


# ---- the run folder -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def starvla_run(tmp_path_factory):
    """A StarVLA run folder: config.yaml, dataset_statistics.json, checkpoints/steps_{10,20}_pytorch_model.pt.

    The VLM weights differ from the base folder's (fine-tuned), so a converter that loaded the base
    weights instead would fail the equality tests."""
    root = tmp_path_factory.mktemp("starvla")
    base = save_random_backbone("qwen3_vl", "tiny", root / "base_vlm")
    _, model_cls = family("qwen3_vl").classes()
    source = model_cls.from_pretrained(str(base)).eval()
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in source.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    torch.manual_seed(3)
    ref = RefHead(source.config.text_config.hidden_size).eval()
    with torch.no_grad():  # biases away from their zero init, so a bias left unmapped shows
        for p in ref.parameters():
            p.add_(0.02 * torch.randn(p.shape, generator=g))
    state = {"qwen_vl_interface.model." + k: v.clone() for k, v in source.state_dict().items()}
    state.update({"action_model." + k: v.clone() for k, v in ref.state_dict().items()})
    run = root / "run"
    (run / "checkpoints").mkdir(parents=True)
    torch.save(state, run / "checkpoints" / "steps_10_pytorch_model.pt")
    torch.save(state, run / "checkpoints" / "steps_20_pytorch_model.pt")
    (run / "config.yaml").write_text(yaml.safe_dump({"framework": {
        "name": "QwenGR00T", "qwenvl": {"base_vlm": str(base)}, "action_model": ACTION_MODEL}}))
    action = {"mean": [0.0] * 7, "std": [1.0] * 7, "min": [-2.0, -1, -1, -1, -1, 0.3, 0.0],
              "max": [2.0, 1, 1, 1, 1, 0.3, 1.0], "q01": [-1.5, -0.9, -0.8, -0.9, -0.9, 0.3, 0.0],
              "q99": [1.5, 0.9, 0.7, 0.9, 0.9, 0.3, 1.0], "mask": [True] * 6 + [False]}
    st = {"mean": [0.1] * 9, "std": [2.0] * 9, "min": [-3.0] * 9, "max": [3.0] * 9, "q01": [-2.0] * 9,
          "q99": [2.0] * 9}
    (run / "dataset_statistics.json").write_text(json.dumps({"franka": {"action": action, "state": st}}))
    return run, base, source, state, ref


@pytest.fixture(scope="module")
def imported(starvla_run, tmp_path_factory):
    run, *_ = starvla_run
    out = tmp_path_factory.mktemp("imported") / "policy"
    assert main(["import", "starvla", str(run), "--out", str(out)]) == 0
    return out


def test_every_key_maps_and_every_tensor_is_the_checkpoints(starvla_run, imported):
    from harness.models.policy import QwenGR00T

    _, _, _, state, _ = starvla_run
    policy = QwenGR00T.from_pretrained(imported)
    assert policy.cfg.head.kind == "gr00t_n15" and policy.projector is None
    mine = policy.state_dict()
    mapped = {}
    for key, value in state.items():
        if key.startswith("qwen_vl_interface.model.model."):
            mapped["backbone.vlm." + key[len("qwen_vl_interface.model.model."):]] = value
        elif key.startswith("action_model."):
            mapped["head." + key[len("action_model."):]] = value
    assert set(mapped) == set(mine)  # one to one: nothing left over on either side
    for key, value in mapped.items():
        assert torch.equal(mine[key], value), key

    meta = json.loads((imported / "policy.json").read_text())
    assert meta["source"] == "released" and meta["imported"]["step"] == 20
    assert meta["imported"]["run"] == str(starvla_run[0].resolve()) and meta["imported"]["defaulted"] == []
    assert meta["imported"]["left_out"] == ["qwen_vl_interface.model.lm_head.weight"]  # a policy has no LM head
    head = meta["model"]["head"]
    assert (head["hidden"], head["layers"], head["heads"], head["chunk"], head["flow_steps"]) == (768, 2, 12, 8, 4)
    assert head["time_sampling"] == "beta" and head["gr00t"]["dropout"] == 0.2


def test_predict_action_and_training_loss_equal_the_reference_head(starvla_run, imported):
    from harness.models.policy import QwenGR00T

    _, _, source, _, ref = starvla_run
    policy = QwenGR00T.from_pretrained(imported).eval()
    cfg = load_config("tiny", overrides=[f"model.head.chunk={policy.cfg.head.chunk}"])  # the imported head's
    backbone = VLBackbone.from_hf(source, policy.backbone.tokenizer, cfg.model).eval()
    batch = make_batch(cfg, batch_size=2)
    inputs = backbone.encode(batch["images"], batch["instruction"])
    noise = torch.randn(2, 8, 7, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        vl = backbone(inputs)[-1]  # StarVLA's hidden_states[-1]
        mask = inputs["attention_mask"].bool()
        want = ref.sample(vl, batch["state"][:, None], noise, mask)
        got = policy.predict_action(batch["images"], batch["instruction"], batch["state"], noise=noise)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    assert not torch.allclose(want, noise, atol=1e-3)  # the head moved the noise

    # GR00T's loss at t is the policy's at the paper's tau = 1 - t (the same x_t, the opposite velocity)
    tau = torch.tensor([0.25, 0.875])
    t = 1 - tau  # exactly as the head discretises it
    with torch.no_grad():
        want = ref.loss(vl, batch["actions"], batch["state"][:, None], noise, t, mask)
        got = policy({**batch, "flow_noise": noise, "flow_tau": tau})["action_loss"]
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


def test_statistics_unnormalise_as_starvla_does(imported):
    from harness.models.normalization import load_normalization

    state_norm, action_norm, _ = load_normalization(imported)
    stats = json.loads((imported / "normalization.json").read_text())["action"]["stats"]
    y = np.random.default_rng(0).uniform(-1.5, 1.5, (8, 7))
    np.testing.assert_allclose(action_norm.unnormalize(y), starvla_unnormalize(y, stats), rtol=1e-6, atol=1e-6)
    # an action StarVLA normalised (masked dims onto [-1, 1] from [q01, q99], the gripper as it is) comes back
    a = np.array([[1.2, -0.5, 0.1, 0.0, 0.8, 0.3, 1.0]])
    lo, hi = np.array(stats["q01"]), np.array(stats["q99"])
    spread = np.where(hi > lo, hi - lo, 1.0)
    normalised = np.where(stats["mask"], 2 * (a - lo) / spread - 1, a)
    np.testing.assert_allclose(action_norm.unnormalize(normalised), a, atol=1e-6)
    np.testing.assert_allclose(state_norm.normalize(np.full(9, 1.5)), np.full(9, 0.5), atol=1e-6)  # min_max


def test_min_max_bounds_and_the_dataset_key(starvla_run, tmp_path, capsys):
    from harness.models.normalization import load_normalization

    run, *_ = starvla_run
    out = tmp_path / "mm"
    assert main(["import", "starvla", str(run), "--out", str(out), "--action-bounds", "min_max",
                 "--dataset-key", "franka", "--state-norm", "none"]) == 0
    state_norm, action_norm, _ = load_normalization(out)
    stats = json.loads((out / "normalization.json").read_text())["action"]["stats"]
    y = np.linspace(-1.2, 1.2, 7)[None]
    np.testing.assert_allclose(action_norm.unnormalize(y), starvla_unnormalize(y, stats, "min", "max"), atol=1e-6)
    np.testing.assert_allclose(state_norm.normalize(np.arange(9.0)), np.arange(9.0))
    capsys.readouterr()
    assert main(["import", "starvla", str(run), "--out", str(tmp_path / "x"), "--dataset-key", "bridge"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'bridge' is not in dataset_statistics.json; it holds: franka" in err[0], err


def test_export_keeps_the_policy_and_its_provenance(imported, tmp_path):
    from harness.models.export import export_policy
    from harness.models.policy import QwenGR00T

    out = export_policy(imported, tmp_path / "deploy")
    a, b = QwenGR00T.from_pretrained(imported), QwenGR00T.from_pretrained(out)
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())
    meta = json.loads((out / "policy.json").read_text())
    assert meta["source"] == "released" and meta["imported"]["step"] == 20
    assert (out / "normalization.json").read_bytes() == (imported / "normalization.json").read_bytes()


def test_one_checkpoint_imported_from_two_copies_is_one_checkpoint(starvla_run, imported, tmp_path):
    """The checkpoint id is content: the import's recorded folders (run, weights, base VLM) differ, the id
    does not; another step of the run is another checkpoint."""
    import shutil

    from harness.eval.policies import checkpoint_id

    run, base, *_ = starvla_run
    copy = tmp_path / "elsewhere" / "run"
    shutil.copytree(run, copy)
    shutil.copytree(base, tmp_path / "elsewhere" / "base_vlm")
    again = tmp_path / "again"
    assert main(["import", "starvla", str(copy), "--out", str(again),
                 "--base-vlm", str(tmp_path / "elsewhere" / "base_vlm")]) == 0
    recorded = [json.loads((p / "policy.json").read_text())["imported"] for p in (imported, again)]
    assert recorded[0]["run"] != recorded[1]["run"] and recorded[0]["base_vlm"] != recorded[1]["base_vlm"]
    assert checkpoint_id(imported) == checkpoint_id(again)
    other = tmp_path / "step10"
    assert main(["import", "starvla", str(copy / "checkpoints" / "steps_10_pytorch_model.pt"), "--out", str(other),
                 "--base-vlm", str(tmp_path / "elsewhere" / "base_vlm")]) == 0
    assert checkpoint_id(other) != checkpoint_id(imported)


def test_an_evaluation_of_the_import_records_source_released(imported, tmp_path):
    from analysis.load import load_results
    from harness import results

    store = tmp_path / "store"
    # framed by another preset than the import's: the run still records the checkpoint's own model
    assert main(["eval", str(imported), "--preset", "tiny-qwen35", "eval.tasks=[lift]", "eval.episodes_per_task=1",
                 "eval.max_steps=6", "eval.replan_every=6", "--out", str(store), "--quiet"]) == 0
    [folder] = list(results.iter_run_dirs(store))
    run = results.read_run(folder)
    assert run.checkpoint["source"] == "released" and run.checkpoint["step"] == 20
    assert run.config["model"]["backbone"]["family"] == "qwen3_vl"
    assert run.config["model"]["head"]["kind"] == "gr00t_n15"
    runs = load_results(store).runs
    assert list(runs["checkpoint.source"]) == ["released"]


def test_a_training_step_with_the_gr00t_head_and_the_projector(tmp_path):
    from harness.models.policy import QwenGR00T

    cfg = load_config("tiny", overrides=["model.head.kind=gr00t_n15", "model.head.time_sampling=beta",
                                         "model.head.gr00t.dropout=0.1", "align.weight=0.5"])
    torch.manual_seed(0)
    policy = QwenGR00T.build(cfg.model, cfg.align)
    batch = make_batch(cfg, batch_size=2)
    batch["teacher_features"] = torch.randn(2, len(cfg.model.views), cfg.align.teacher_dim)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    before = {k: v.clone() for k, v in policy.head.state_dict().items()}
    out = policy(batch, generator=torch.Generator().manual_seed(0))
    assert set(out) == {"loss", "action_loss", "align_loss"}
    out["loss"].backward()
    opt.step()
    changed = [k for k, v in policy.head.state_dict().items() if not torch.equal(v, before[k])]
    assert len(changed) == len(before)  # every head tensor got a gradient and moved
    assert policy.projector is not None
    # the deployed policy is the head plus the backbone, the projector dropped, and it reloads
    policy.save_pretrained(tmp_path / "ckpt")
    again = QwenGR00T.from_pretrained(tmp_path / "ckpt")
    assert again.cfg.head == cfg.model.head
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in policy.state_dict().items())


def test_the_two_heads_share_the_paper_interface_but_not_a_layout():
    from harness.models.policy import QwenGR00T

    thaw = QwenGR00T.build(load_config("tiny").model)
    gr00t = QwenGR00T.build(load_config("tiny", overrides=["model.head.kind=gr00t_n15"]).model)
    assert "head.model.transformer_blocks.0.attn1.to_q.weight" in gr00t.state_dict()
    assert not any(k.startswith("head.model.") for k in thaw.state_dict())


def _variant(run, dest, state=None, config=None, stats=True):
    (dest / "checkpoints").mkdir(parents=True)
    torch.save(state if state is not None else torch.load(run / "checkpoints" / "steps_20_pytorch_model.pt"),
               dest / "checkpoints" / "steps_1_pytorch_model.pt")
    (dest / "config.yaml").write_text(config if config is not None else (run / "config.yaml").read_text())
    if stats is True:
        (dest / "dataset_statistics.json").write_bytes((run / "dataset_statistics.json").read_bytes())
    elif stats:
        (dest / "dataset_statistics.json").write_text(json.dumps(stats))
    return dest


@pytest.mark.parametrize("case, needle", [
    ("head_missing", "the checkpoint lacks 'action_model.model.proj_out_2.bias' of the head"),
    ("head_extra", "'action_model.vlln.weight' is not part of GR00T N1.5's head"),
    ("head_shape", "'action_model.future_tokens.weight' has shape (5, 768), framework.action_model gives (4, 768)"),
    ("head_config", "diffusion_model_cfg.norm_type is 'layer_norm'; the gr00t_n15 head implements 'ada_norm' only"),
    ("several_datasets", "holds 2 datasets (franka, bridge): choose the one"),
    ("stats_width", "dataset_statistics.json[franka].action.q99 must hold 7 values"),
])
def test_a_whole_policy_import_refuses_bad_heads_in_one_line(starvla_run, tmp_path, capsys, case, needle):
    run, _, _, state, _ = starvla_run
    src = tmp_path / "run"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    stats = json.loads((run / "dataset_statistics.json").read_text())
    if case == "head_missing":
        _variant(run, src, state={k: v for k, v in state.items() if k != "action_model.model.proj_out_2.bias"})
    elif case == "head_extra":
        _variant(run, src, state={**state, "action_model.vlln.weight": torch.ones(768)})
    elif case == "head_shape":
        _variant(run, src, state={**state, "action_model.future_tokens.weight": torch.zeros(5, 768)})
    elif case == "head_config":
        cfg["framework"]["action_model"]["diffusion_model_cfg"]["norm_type"] = "layer_norm"
        _variant(run, src, config=yaml.safe_dump(cfg))
    elif case == "several_datasets":
        _variant(run, src, stats={**stats, "bridge": stats["franka"]})
    elif case == "stats_width":
        stats["franka"]["action"]["q99"] = [1.0] * 6
        _variant(run, src, stats=stats)
    capsys.readouterr()
    assert main(["import", "starvla", str(src), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "out").exists()


def test_backbone_import_loads_with_the_checkpoint_weights_and_gives_its_hidden_states(starvla_run, tmp_path):
    run, _, source, state, _ = starvla_run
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

    run, _, _, state, _ = starvla_run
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
    run, _, _, state, _ = starvla_run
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
