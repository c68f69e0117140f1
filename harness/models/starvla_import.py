"""Reading a StarVLA QwenGR00T checkpoint: its run folder, its key layout, what maps onto this harness.

StarVLA (starVLA/starVLA, `baseframework.from_pretrained` / `read_mode_config`) keeps a run as::

    <run>/config.yaml               the training config (framework.name, framework.qwenvl.base_vlm,
                                    framework.action_model.*); older runs have config.json
    <run>/dataset_statistics.json   {dataset_key: {"action": {min, max, q01, q99, mask, ...},
                                    "state": {...}}}: what actions are un-normalised with
    <run>/checkpoints/steps_<N>_pytorch_model.pt (or .safetensors): one flat state dict of the
                                    framework module

QwenGR00T's state dict has two parts:

    qwen_vl_interface.model.<key>   the whole transformers Qwen*-VL ForConditionalGeneration
    action_model.<key>              GR00T N1.5's flow-matching head (DiT with AdaLayerNorm blocks,
                                    timestep encoder, future tokens, action encoder/decoder MLPs)

The backbone part maps one to one onto the transformers model this harness builds for the same
family (`qwen_vl_interface.model.model.<k>` is the policy's `backbone.vlm.<k>`; the LM head is
not part of a policy). The head part maps one to one onto `model.head.kind: gr00t_n15`
(harness/models/gr00t_head.py), whose configuration is read from `framework.action_model`:
every key must be one of that head's, in its shape, and every one of its keys must be present.

Statistics become the policy's normalization.json. StarVLA un-normalises an action by clipping
it to [-1, 1] and mapping the dimensions its `mask` marks from [-1, 1] onto [q01, q99] (its
`FrameworkTools.unnormalize_actions`; its LIBERO and RoboCasa-GR1 clients of 2025 map onto
[min, max] instead: `action_bounds`), leaving unmasked dimensions (the gripper) as predicted.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from harness.config_schema import Gr00tHeadConfig, HeadConfig
from harness.errors import ConfigError, ThawError
from harness.io import load_safetensors, load_yaml, read_json_file
from harness.models.meta import assign_state, parameters_on_meta

FRAMEWORK = "QwenGR00T"
BACKBONE_PREFIX = "qwen_vl_interface.model."
HEAD_PREFIX = "action_model."
STATISTICS = "dataset_statistics.json"
WEIGHTS = re.compile(r"steps_(\d+)_pytorch_model\.(pt|safetensors)$")
# transformers model_type of the checkpoint's VLM -> this harness's backbone family
FAMILIES = {"qwen3_vl": "qwen3_vl", "qwen3_5": "qwen3_5"}


@dataclass(frozen=True)
class StarVLARun:
    run_dir: Path
    weights: Path
    step: int | None
    config: dict[str, Any]
    statistics: dict[str, Any]


def locate(path: str | Path) -> StarVLARun:
    """A run folder, its checkpoints/ folder, or one weights file -> the run and its newest weights."""
    path = Path(path)
    if path.is_file():
        weights = path
        run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    else:
        if not path.is_dir():
            raise ThawError(f"StarVLA checkpoint '{path}' does not exist (give a run folder, its checkpoints/ "
                            "folder or a steps_<N>_pytorch_model.pt file)")
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = sorted((int(m.group(1)), f) for f in folder.iterdir() if (m := WEIGHTS.search(f.name)))
        if not found:
            raise ThawError(f"no steps_<N>_pytorch_model.pt or .safetensors in '{folder}': not a StarVLA "
                            "run folder (expected <run>/checkpoints/steps_<N>_pytorch_model.pt)")
        weights = found[-1][1]
        run_dir = folder.parent if folder.name == "checkpoints" else folder
    if weights.suffix not in (".pt", ".safetensors"):
        raise ThawError(f"'{weights}' is neither a .pt nor a .safetensors state dict")
    step = WEIGHTS.search(weights.name)
    return StarVLARun(run_dir, weights, int(step.group(1)) if step else None,
                      _read_config(run_dir), _read_statistics(run_dir))


def _read_config(run_dir: Path) -> dict[str, Any]:
    if (run_dir / "config.yaml").is_file():
        cfg = load_yaml(run_dir / "config.yaml", "StarVLA config", ThawError)
    elif (run_dir / "config.json").is_file():
        cfg = read_json_file(run_dir / "config.json", "StarVLA config")
    else:
        raise ThawError(f"no config.yaml or config.json in '{run_dir}': StarVLA keeps the training config "
                        "beside checkpoints/")
    name = (cfg.get("framework") or {}).get("name") if isinstance(cfg, dict) else None
    if name != FRAMEWORK:
        raise ThawError(f"'{run_dir}' is a StarVLA {name or 'unnamed'} run (framework.name); only "
                        f"{FRAMEWORK} checkpoints map onto this harness's policy")
    return cfg


def _read_statistics(run_dir: Path) -> dict[str, Any]:
    path = run_dir / STATISTICS
    if not path.is_file():
        raise ThawError(f"no {STATISTICS} in '{run_dir}': the actions cannot be un-normalised without it")
    stats = read_json_file(path, "StarVLA dataset statistics")
    if not isinstance(stats, dict) or not stats or not all(isinstance(v, dict) and "action" in v
                                                           for v in stats.values()):
        raise ThawError(f"{path} is not StarVLA dataset statistics ({{dataset: {{\"action\": {{...}}}}}})")
    return stats


def load_state(weights: Path) -> dict[str, torch.Tensor]:
    """The flat state dict; `.pt` through torch's weights-only loader (no pickle of a downloaded file)."""
    if weights.suffix == ".safetensors":
        return load_safetensors(weights, "StarVLA weights")
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's to fix, said in one line
        reason = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise ThawError(f"StarVLA weights '{weights}' cannot be read as a state dict ({reason})") from None
    if not isinstance(state, dict) or not all(torch.is_tensor(v) for v in state.values()):
        raise ThawError(f"'{weights}' holds no flat state dict of tensors (a StarVLA checkpoint is one)")
    return state


def split_state(state: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """(backbone keys below qwen_vl_interface.model., head keys below action_model.); any other key
    is refused."""
    backbone, head = {}, {}
    for key, value in state.items():
        if key.startswith(BACKBONE_PREFIX):
            backbone[key[len(BACKBONE_PREFIX):]] = value
        elif key.startswith(HEAD_PREFIX):
            head[key[len(HEAD_PREFIX):]] = value
        else:
            raise ThawError(f"StarVLA key '{key}' is neither backbone ({BACKBONE_PREFIX}*) nor action head "
                            f"({HEAD_PREFIX}*): not a {FRAMEWORK} checkpoint")
    if not backbone:
        raise ThawError(f"no {BACKBONE_PREFIX}* keys in the checkpoint: not a {FRAMEWORK} checkpoint")
    return backbone, head


def base_vlm_folder(run: StarVLARun, given: str | Path | None) -> Path:
    """The VLM folder the run started from: its config.json and tokenizer describe the backbone the
    checkpoint's weights fill (StarVLA keeps weights only)."""
    named = ((run.config.get("framework") or {}).get("qwenvl") or {}).get("base_vlm")
    folder = Path(given) if given is not None else Path(named) if named else None
    if folder is None or not (folder / "config.json").is_file():
        where = f"'{folder}'" if folder is not None else "nowhere (framework.qwenvl.base_vlm is unset)"
        raise ThawError(f"the base VLM's config.json is {where} not found: pass --base-vlm DIR, a local "
                        "folder of the model the run fine-tuned (config.json + tokenizer)")
    return folder


def _base_config(run: StarVLARun, base_vlm: str | Path | None):
    from transformers import AutoConfig

    base = base_vlm_folder(run, base_vlm)
    hf_config = AutoConfig.from_pretrained(str(base))
    fam = FAMILIES.get(hf_config.model_type)
    if fam is None:
        raise ThawError(f"the base VLM is a {hf_config.model_type} model; this harness builds "
                        f"{', '.join(FAMILIES)} backbones")
    return base, hf_config, fam


def check_backbone(state: dict[str, torch.Tensor], hf_config, fam: str) -> None:
    """Every backbone key must be the base VLM architecture's, in its shape, and none missing."""
    from harness.models.architectures import family

    _, model_cls = family(fam).classes()
    with torch.device("meta"):  # the architecture's names and shapes only; no weights are made
        model = model_cls._from_config(hf_config)
    expected = model.state_dict()
    for key, value in state.items():
        if key not in expected:
            raise ThawError(f"StarVLA key '{BACKBONE_PREFIX}{key}' does not map onto a {hf_config.model_type} "
                            f"model of the base VLM's config (is --base-vlm the model this run fine-tuned?)")
        if tuple(value.shape) != tuple(expected[key].shape):
            raise ThawError(f"StarVLA key '{BACKBONE_PREFIX}{key}' has shape {tuple(value.shape)}, the base VLM's "
                            f"config gives {tuple(expected[key].shape)}")
    missing = [k for k in expected if k not in state and not _tied(k, hf_config)]
    if missing:
        raise ThawError(f"the checkpoint lacks '{BACKBONE_PREFIX}{missing[0]}' of the base VLM "
                        f"({len(missing)} keys missing)")


def import_backbone(run: StarVLARun, out: str | Path, base_vlm: str | Path | None = None) -> tuple[Path, str, int]:
    """Write the checkpoint's VLM as a transformers folder `model.backbone.weights` loads.

    Returns (folder, harness family, tensors written). Every key must match the base VLM's
    architecture, name and shape; the first that does not is named."""
    from safetensors.torch import save_file
    from transformers import AutoTokenizer

    from harness.io import atomic_dir

    base, hf_config, fam = _base_config(run, base_vlm)
    state, _ = split_state(load_state(run.weights))
    check_backbone(state, hf_config, fam)
    if _tied("lm_head.weight", hf_config):  # transformers ties it back on load; safetensors refuses shared memory
        state.pop("lm_head.weight", None)
    tokenizer = AutoTokenizer.from_pretrained(str(base))
    out = Path(out)
    with atomic_dir(out) as tmp:
        hf_config.save_pretrained(str(tmp))
        tokenizer.save_pretrained(str(tmp))
        save_file({k: v.contiguous() for k, v in state.items()}, str(tmp / "model.safetensors"),
                  metadata={"format": "pt"})
        (tmp / "starvla_import.json").write_text(json.dumps({
            "source": "released", "framework": FRAMEWORK, "weights": str(run.weights), "step": run.step,
            "base_vlm": str(base), "family": fam, "head": "not imported (--backbone-only)"}, indent=2))
    return out, fam, len(state)


def _tied(key: str, hf_config) -> bool:
    """lm_head.weight is the embedding matrix itself where the model ties them."""
    text = getattr(hf_config, "text_config", hf_config)
    tied = getattr(hf_config, "tie_word_embeddings", None) or getattr(text, "tie_word_embeddings", False)
    return key == "lm_head.weight" and bool(tied)


# ---- the action head ---------------------------------------------------------------------------

# StarVLA's DiT sizes by framework.action_model.action_model_type: (input_embedding_dim,
# attention_head_dim, num_attention_heads); diffusion_model_cfg may override the last two
DIT_TYPES = {"DiT-B": (768, 64, 12), "DiT-L": (1536, 48, 32)}
# What QwenGR00T fills in for an action_model key its YAML leaves out (QwenGR00TDefaultConfig)
ACTION_MODEL_DEFAULTS: dict[str, Any] = {
    "action_model_type": "DiT-B", "hidden_size": 1024, "add_pos_embed": True, "max_seq_len": 1024,
    "action_dim": 7, "state_dim": 7, "action_horizon": 8, "noise_beta_alpha": 1.5, "noise_beta_beta": 1.0,
    "noise_s": 0.999, "num_timestep_buckets": 1000, "num_inference_timesteps": 4, "num_target_vision_tokens": 32}
DIFFUSION_DEFAULTS: dict[str, Any] = {
    "dropout": 0.2, "final_dropout": True, "interleave_self_attention": True, "norm_type": "ada_norm",
    "num_layers": 16, "output_dim": 1024, "positional_embeddings": None,
    # the DiT's own defaults below QwenGR00T's
    "attention_bias": True, "activation_fn": "gelu-approximate", "norm_elementwise_affine": False, "norm_eps": 1e-5,
    "max_num_positional_embeddings": 512}
DIT_OWN = ("attention_bias", "activation_fn", "norm_elementwise_affine", "norm_eps", "max_num_positional_embeddings")
# keys whose null is a setting (no state encoder; no in-block positions), not a missing value
NULLABLE = ("state_dim", "positional_embeddings")
# DiT settings this head implements in one way only: another value is refused, not approximated
FIXED = {"norm_type": "ada_norm", "activation_fn": "gelu-approximate", "norm_elementwise_affine": False,
         "norm_eps": 1e-5}


def head_config(run: StarVLARun, state_dim_fallback: int) -> tuple[HeadConfig, list[str]]:
    """framework.action_model -> the gr00t_n15 HeadConfig, and the keys filled from QwenGR00T's defaults."""
    am = dict((run.config.get("framework") or {}).get("action_model") or {})
    defaulted: list[str] = []

    def get(table: dict, defaults: dict, key: str, where: str):
        if key in table and (table[key] is not None or key in NULLABLE):
            return table[key]
        if key not in DIT_OWN:  # the DiT's own defaults are what every QwenGR00T run builds with
            defaulted.append(f"{where}{key}")
        return defaults[key]

    def a(key):
        return get(am, ACTION_MODEL_DEFAULTS, key, "framework.action_model.")

    kind = a("action_model_type")
    if kind not in DIT_TYPES:
        raise ThawError(f"framework.action_model.action_model_type is {kind!r}; QwenGR00T's DiT types are "
                        f"{', '.join(DIT_TYPES)}")
    width, head_dim, heads = DIT_TYPES[kind]
    dmc = dict(am.get("diffusion_model_cfg") or {})
    if "use_canonical_forward" in dmc and dmc["use_canonical_forward"] is not None:  # StarVLA's older alias
        dmc["interleave_self_attention"] = bool(dmc["use_canonical_forward"])

    def d(key):
        return get(dmc, DIFFUSION_DEFAULTS, key, "framework.action_model.diffusion_model_cfg.")

    heads = int(dmc.get("num_attention_heads", heads))
    head_dim = int(dmc.get("attention_head_dim", head_dim))
    if heads * head_dim != width:
        raise ThawError(f"diffusion_model_cfg gives a DiT {heads}x{head_dim} = {heads * head_dim} wide, but "
                        f"{kind}'s tokens are {width} wide: not a model QwenGR00T can build")
    for key, want in FIXED.items():
        if d(key) != want:
            raise ThawError(f"framework.action_model.diffusion_model_cfg.{key} is {d(key)!r}; the gr00t_n15 head "
                            f"implements {want!r} only")
    if dmc.get("ff_inner_dim") is not None:
        raise ThawError("framework.action_model.diffusion_model_cfg.ff_inner_dim is set; the gr00t_n15 head's "
                        "feed-forward is 4x the DiT width")
    positions = d("positional_embeddings")
    if positions not in (None, "sinusoidal"):
        raise ThawError(f"diffusion_model_cfg.positional_embeddings is {positions!r}; the DiT knows null or sinusoidal")
    horizon = am.get("action_horizon")
    if horizon is None and am.get("future_action_window_size") is not None:  # older configs: horizon - 1
        horizon = int(am["future_action_window_size"]) + 1
    horizon = int(horizon) if horizon is not None else a("action_horizon")
    state_dim = a("state_dim")
    g = Gr00tHeadConfig(
        mlp_hidden=int(a("hidden_size")), output_dim=int(d("output_dim")), future_tokens=int(a("num_target_vision_tokens")),
        add_pos_embed=bool(a("add_pos_embed")), max_seq_len=int(a("max_seq_len")),
        interleave_self_attention=bool(d("interleave_self_attention")),
        block_positions="sinusoidal" if positions == "sinusoidal" else "none",
        max_block_positions=int(d("max_num_positional_embeddings")), use_state=bool(state_dim),
        dropout=float(d("dropout")), final_dropout=bool(d("final_dropout")), attention_bias=bool(d("attention_bias")),
        timestep_buckets=int(a("num_timestep_buckets")))
    head = HeadConfig(
        kind="gr00t_n15", hidden=width, layers=int(d("num_layers")), heads=heads, mlp_ratio=4, chunk=horizon,
        action_dim=int(a("action_dim")), state_dim=int(state_dim) if state_dim else state_dim_fallback,
        flow_steps=int(a("num_inference_timesteps")), time_sampling="beta", beta_alpha=float(a("noise_beta_alpha")),
        beta_beta=float(a("noise_beta_beta")), beta_s=float(a("noise_s")), action_loss="mean", layer="final", gr00t=g)
    return head, defaulted


def check_head(state: dict[str, torch.Tensor], head: HeadConfig, context_dim: int) -> None:
    """Every head key must be the gr00t_n15 head's, in its shape, and none missing."""
    from harness.models.gr00t_head import Gr00tN15Head

    with torch.device("meta"):
        expected = Gr00tN15Head(head, context_dim).state_dict()
    for key, value in state.items():
        if key not in expected:
            raise ThawError(f"StarVLA key '{HEAD_PREFIX}{key}' is not part of GR00T N1.5's head as "
                            "framework.action_model configures it")
        if tuple(value.shape) != tuple(expected[key].shape):
            raise ThawError(f"StarVLA key '{HEAD_PREFIX}{key}' has shape {tuple(value.shape)}, framework.action_model "
                            f"gives {tuple(expected[key].shape)}")
    missing = [k for k in expected if k not in state]
    if missing:
        raise ThawError(f"the checkpoint lacks '{HEAD_PREFIX}{missing[0]}' of the head framework.action_model "
                        f"configures ({len(missing)} keys missing)")


# ---- statistics ---------------------------------------------------------------------------------

BOUNDS = {"min_max": ("min", "max"), "q01_q99": ("q01", "q99")}
STATE_NORMS = ("min_max", "q01_q99", "mean_std", "none")
STAT_KEYS = ("mean", "std", "min", "max", "q01", "q99")


def dataset_key(run: StarVLARun, given: str | None) -> str:
    keys = list(run.statistics)
    if given is None:
        if len(keys) > 1:
            raise ThawError(f"{STATISTICS} holds {len(keys)} datasets ({', '.join(keys)}): choose the one whose "
                            "statistics un-normalise the actions with --dataset-key")
        return keys[0]
    if given not in run.statistics:
        raise ThawError(f"--dataset-key {given!r} is not in {STATISTICS}; it holds: {', '.join(keys)}")
    return given


def _vector(block: dict, key: str, n: int, where: str) -> list:
    value = block.get(key)
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, list) else "none"
        raise ThawError(f"{where}.{key} must hold {n} values (the head's width), it holds {got}")
    return value


def convert_statistics(run: StarVLARun, key: str, head: HeadConfig, action_bounds: str,
                       state_norm: str) -> tuple[dict, dict]:
    """(state, action) entries of normalization.json (harness.models.normalization) that un-normalise as
    StarVLA does: clip to [-1, 1], masked dims mapped onto the bounds, the others as predicted."""
    if action_bounds not in BOUNDS:
        raise ThawError(f"action bounds must be one of {', '.join(BOUNDS)}, got {action_bounds!r}")
    if state_norm not in STATE_NORMS:
        raise ThawError(f"state normalisation must be one of {', '.join(STATE_NORMS)}, got {state_norm!r}")
    block = run.statistics[key]
    where = f"{STATISTICS}[{key}].action"
    action = block["action"]
    stats = {k: _vector(action, k, head.action_dim, where) for k in BOUNDS[action_bounds]}
    stats.update({k: action[k] for k in STAT_KEYS if k in action and k not in stats})
    if action.get("mask") is not None:
        stats["mask"] = [bool(m) for m in _vector(action, "mask", head.action_dim, where)]
    action_entry = {"mode": action_bounds, "stats": stats, "clip": True, "source": where}
    state = block.get("state")
    if not head.gr00t.use_state or state_norm == "none" or not isinstance(state, dict):
        n = head.state_dim
        why = ("the head reads no state" if not head.gr00t.use_state else
               "--state-norm none" if state_norm == "none" else f"{STATISTICS}[{key}] has no state statistics")
        state_entry = {"mode": "none", "stats": {"mean": [0.0] * n, "std": [1.0] * n, "min": [-1.0] * n,
                                                 "max": [1.0] * n}, "note": f"raw state passes through ({why})"}
    else:
        swhere = f"{STATISTICS}[{key}].state"
        needs = {"min_max": ("min", "max"), "q01_q99": ("q01", "q99"), "mean_std": ("mean", "std")}[state_norm]
        sstats = {k: _vector(state, k, head.state_dim, swhere) for k in needs}
        sstats.update({k: state[k] for k in STAT_KEYS if k in state and k not in sstats})
        # no mask for the state: StarVLA's mask marks the action dimensions it rescales
        state_entry = {"mode": state_norm, "stats": sstats, "source": swhere}
    return state_entry, action_entry


# ---- the whole policy ---------------------------------------------------------------------------

def _dtype_name(state: dict[str, torch.Tensor]) -> str:
    floats = {v.dtype for v in state.values() if v.is_floating_point()}
    for name, dtype in (("bfloat16", torch.bfloat16), ("float16", torch.float16)):
        if floats == {dtype}:
            return name
    return "float32"


@dataclass(frozen=True)
class Imported:
    folder: Path
    family: str
    tensors: int
    dataset_key: str
    defaulted: list[str]


def import_policy(run: StarVLARun, out: str | Path, base_vlm: str | Path | None = None,
                  dataset: str | None = None, action_bounds: str = "q01_q99", state_norm: str = "min_max",
                  preset: str | None = None) -> Imported:
    """The whole checkpoint as a harness policy folder: backbone and GR00T N1.5 head weights one to
    one, the head's config from framework.action_model, the statistics as normalization.json, the
    provenance (source: released, the run, its step) in policy.json, and a config.yaml whose model
    section is the policy's (so `thaw eval POLICY` records it). `preset` frames what the checkpoint
    does not say: camera views, image size, the benchmark sections of config.yaml."""
    import yaml
    from transformers import AutoTokenizer

    from harness.config import config_to_dict, load_config, validate
    from harness.config_schema import RunConfig
    from harness.io import atomic_dir
    from harness.models.architectures import family
    from harness.models.backbone import DTYPES, VLBackbone
    from harness.models.normalization import write_normalization
    from harness.models.policy import QwenGR00T

    base, hf_config, fam = _base_config(run, base_vlm)
    key = dataset_key(run, dataset)
    frame = load_config(preset) if preset else RunConfig()
    head, defaulted = head_config(run, frame.model.head.state_dim)
    state = load_state(run.weights)
    backbone_state, head_state = split_state(state)
    check_backbone(backbone_state, hf_config, fam)
    context_dim = int(hf_config.text_config.hidden_size)
    check_head(head_state, head, context_dim)
    state_entry, action_entry = convert_statistics(run, key, head, action_bounds, state_norm)

    dtype = _dtype_name(backbone_state)
    model_cfg = dataclasses.replace(frame.model, head=head, backbone=dataclasses.replace(
        frame.model.backbone, family=fam, weights=None, dtype=dtype))
    # a released checkpoint has no THAW projector: its config is a baseline's (align.weight 0)
    cfg = dataclasses.replace(frame, model=model_cfg, align=dataclasses.replace(frame.align, weight=0.0))
    try:
        validate(cfg)
    except ConfigError as exc:
        raise ThawError(f"framework.action_model does not form a valid harness head: {exc}") from None
    _, model_cls = family(fam).classes()
    with parameters_on_meta():  # no random init beside the checkpoint's tensors: about 1x the weights, not 2x
        model = model_cls._from_config(hf_config, dtype=DTYPES[dtype])
    prefix = "model."  # the ForConditionalGeneration's base model; its LM head is no part of a policy
    assign_state(model.model, {k[len(prefix):]: v for k, v in backbone_state.items() if k.startswith(prefix)},
                 "StarVLA backbone weights")
    backbone = VLBackbone.from_hf(model, AutoTokenizer.from_pretrained(str(base)), model_cfg)
    policy = QwenGR00T(backbone, model_cfg)
    policy.head.load_state_dict(head_state, strict=True)
    record = {"framework": FRAMEWORK, "run": str(run.run_dir.resolve()), "weights": str(run.weights.resolve()),
              "step": run.step, "base_vlm": str(Path(base).resolve()), "dataset_key": key,
              "action_bounds": action_bounds, "state_norm": state_norm, "defaulted": defaulted,
              "left_out": [f"{BACKBONE_PREFIX}{k}" for k in backbone_state if not k.startswith(prefix)]}
    out = Path(out)
    with atomic_dir(out) as tmp:
        policy.save_pretrained(tmp, deploy=True, extra={"source": "released", "imported": record})
        write_normalization(tmp, state_entry, action_entry)
        (tmp / "config.yaml").write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))
    return Imported(out, fam, len(state), key, defaulted)
