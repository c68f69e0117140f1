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
family, so it is converted into a backbone folder that `model.backbone.weights` loads. The action
head does not map: this harness's head (harness/models/action_head.py) is a different DiT
(nn.MultiheadAttention self- and cross-attention per block, an adaLN-zero modulation, its own
state/action encoders), so no weight of GR00T's head has a counterpart, and copying them under
other names would be a guess. A whole-policy import therefore stops at the first head key, naming it.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from harness.errors import ThawError
from harness.io import load_safetensors, load_yaml, read_json_file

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


def split_state(state: dict[str, torch.Tensor], backbone_only: bool) -> dict[str, torch.Tensor]:
    """The backbone's transformers keys. A key outside both parts is refused; a head key is refused
    unless `backbone_only` (then the head is knowingly left behind)."""
    backbone = {}
    for key, value in state.items():
        if key.startswith(BACKBONE_PREFIX):
            backbone[key[len(BACKBONE_PREFIX):]] = value
        elif key.startswith(HEAD_PREFIX):
            if not backbone_only:
                raise ThawError(
                    f"StarVLA key '{key}' does not map: GR00T N1.5's action head has no counterpart in this "
                    "harness's action head (harness/models/action_head.py is a different DiT); import the "
                    "backbone alone with --backbone-only")
        else:
            raise ThawError(f"StarVLA key '{key}' is neither backbone ({BACKBONE_PREFIX}*) nor action head "
                            f"({HEAD_PREFIX}*): not a {FRAMEWORK} checkpoint")
    if not backbone:
        raise ThawError(f"no {BACKBONE_PREFIX}* keys in the checkpoint: not a {FRAMEWORK} checkpoint")
    return backbone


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


def import_backbone(run: StarVLARun, out: str | Path, base_vlm: str | Path | None = None) -> tuple[Path, str, int]:
    """Write the checkpoint's VLM as a transformers folder `model.backbone.weights` loads.

    Returns (folder, harness family, tensors written). Every key must match the base VLM's
    architecture, name and shape; the first that does not is named."""
    from safetensors.torch import save_file
    from transformers import AutoConfig, AutoTokenizer

    from harness.io import atomic_dir
    from harness.models.architectures import family

    base = base_vlm_folder(run, base_vlm)
    hf_config = AutoConfig.from_pretrained(str(base))
    fam = FAMILIES.get(hf_config.model_type)
    if fam is None:
        raise ThawError(f"the base VLM is a {hf_config.model_type} model; this harness builds "
                        f"{', '.join(FAMILIES)} backbones")
    state = split_state(load_state(run.weights), backbone_only=True)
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
            "base_vlm": str(base), "family": fam, "head": "not imported (GR00T N1.5 layout)"}, indent=2))
    return out, fam, len(state)


def _tied(key: str, hf_config) -> bool:
    """lm_head.weight is the embedding matrix itself where the model ties them."""
    text = getattr(hf_config, "text_config", hf_config)
    tied = getattr(hf_config, "tie_word_embeddings", None) or getattr(text, "tie_word_embeddings", False)
    return key == "lm_head.weight" and bool(tied)
