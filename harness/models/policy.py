"""QwenGR00T: a VL backbone + a flow-matching action head, optionally with the THAW projector.

Training: one backbone prefill gives hidden states; the head regresses eps - a at a random
flow time; when `align.weight > 0` each view's image tokens at the aligned layer are
mean-pooled, projected and compared to the cached teacher feature.
Inference: one prefill, then `flow_steps` Euler steps from tau = 1 (noise) to 0 (actions).
The projector exists only for training; `save_pretrained(..., deploy=True)` drops it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file
from torch import nn

from harness import integrity
from harness.batch import Batch
from harness.config import config_to_dict, from_dict
from harness.config_schema import AlignConfig, ModelConfig
from harness.errors import ConfigError, ThawError
from harness.io import atomic_write, read_json_file
from harness.models.action_head import build_head, flow_interpolant, sample_tau
from harness.models.align import Projector, alignment_loss
from harness.models.backbone import VLBackbone, resolve_layer
from harness.models.meta import assign_saved, parameters_on_meta
from harness.models.spans import pool_views

POLICY_FORMAT = "thaw-policy/1"
PROJECTOR_PREFIX = "projector."


class QwenGR00T(nn.Module):
    def __init__(self, backbone: VLBackbone, cfg: ModelConfig, align: AlignConfig | None = None):
        super().__init__()
        self.cfg = cfg
        self.backbone = backbone
        self.head = build_head(cfg.head, backbone.hidden_size)  # model.head.kind: thaw | gr00t_n15
        self.head_layer = resolve_layer(cfg.head.layer, backbone.num_layers, "model.head.layer")
        self.align_cfg = align.checked("model") if align is not None else None
        self.projector: Projector | None = None  # a true baseline has no projector at all
        self.align_layer: int | None = None
        if self.align_cfg is not None:
            self.align_layer = resolve_layer(self.align_cfg.layer, backbone.num_layers, "align.layer")
            self.projector = Projector(backbone.hidden_size, self.align_cfg.teacher_dim,
                                       self.align_cfg.projector_hidden)

    @classmethod
    def build(cls, model: ModelConfig, align: AlignConfig | None = None, dtype: str | None = None) -> QwenGR00T:
        """`dtype`: the backbone's weight dtype if not `model.backbone.dtype` (which stays the recorded
        deployment dtype: a policy saved from float32 masters loads back in it)."""
        return cls(VLBackbone.build(model, dtype), model, align)

    @property
    def device(self) -> torch.device:
        return next(self.head.parameters()).device

    # ---- training ---------------------------------------------------------------------------
    def _inputs(self, images, instructions) -> dict[str, torch.Tensor]:
        inputs = self.backbone.encode(images, instructions)
        return {k: v.to(self.device) for k, v in inputs.items()}

    def forward(self, batch: Batch, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Losses for one batch: `loss` = action_loss + lambda * align_loss."""
        inputs = self._inputs(batch["images"], batch["instruction"])
        hidden = self.backbone(inputs)
        actions = batch["actions"].to(self.device, torch.float32)
        state = batch["state"].to(self.device, torch.float32)
        if "flow_noise" in batch:  # drawn per sample by the trainer, independent of batch splits
            noise = batch["flow_noise"].to(self.device, torch.float32)
            tau = batch["flow_tau"].to(self.device, torch.float32)
        else:
            noise = torch.randn(actions.shape, generator=generator, device=self.device)
            tau = sample_tau(self.cfg.head, actions.shape[0], generator, self.device)
        context = self.head.encode_context(hidden[self.head_layer])
        velocity = self.head(flow_interpolant(actions, noise, tau), tau, state, context, inputs["attention_mask"])
        err = (velocity - (noise - actions)).pow(2)
        keep = None
        if "action_is_pad" in batch:  # chunk steps past the episode end carry no target
            keep = (~batch["action_is_pad"].to(self.device)).unsqueeze(-1).float()
            err = err * keep
        if self.cfg.head.action_loss == "squared_norm":  # Eq. (1) literally: per-sample squared norm
            action_loss = err.sum() / err.shape[0]
        elif keep is not None:  # the mean over every supervised (step, dim)
            action_loss = err.sum() / (keep.sum() * err.shape[-1]).clamp_min(1.0)
        else:
            action_loss = err.mean()
        out = {"action_loss": action_loss, "loss": action_loss}
        if self.projector is not None:
            if "teacher_features" not in batch:
                raise ValueError("align.weight > 0 but the batch carries no teacher_features (is the cache joined?)")
            pooled = pool_views(hidden[self.align_layer], self.backbone.view_masks(inputs["input_ids"]))
            align = alignment_loss(self.projector(pooled), batch["teacher_features"].to(self.device))
            out["align_loss"] = align
            out["loss"] = action_loss + self.align_cfg.weight * align
        return out

    # ---- inference --------------------------------------------------------------------------
    @torch.no_grad()
    def predict_action(self, images, instructions: list[str], state: torch.Tensor,
                       generator: torch.Generator | None = None, steps: int | None = None,
                       noise: torch.Tensor | None = None) -> torch.Tensor:
        """Action chunk [B, K, action_dim]: one backbone prefill, then Euler steps tau 1 -> 0.

        `noise` [B, K, A] is the starting point at tau = 1; evaluation draws it per request so a
        request's actions do not depend on which other requests share its batch.
        """
        steps = steps or self.cfg.head.flow_steps
        inputs = self._inputs(images, instructions)
        hidden = self.backbone(inputs)
        context = self.head.encode_context(hidden[self.head_layer])
        state = state.to(self.device, torch.float32)
        B, K, A = state.shape[0], self.cfg.head.chunk, self.cfg.head.action_dim
        x = (noise.to(self.device, torch.float32) if noise is not None
             else torch.randn((B, K, A), generator=generator, device=self.device))
        return self.head.integrate(x, state, context, inputs["attention_mask"].to(self.device), steps)

    # ---- persistence ------------------------------------------------------------------------
    def save_pretrained(self, folder: str | Path, deploy: bool = False, extra: dict[str, Any] | None = None,
                        state: dict[str, torch.Tensor] | None = None) -> Path:
        """Write policy.json, model.safetensors and backbone/ (HF config + tokenizer).

        deploy=True drops the projector: the result is the baseline architecture exactly.
        `state`: the weights to write instead of this module's own (a sharded trainer's gathered copy).
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        state = state if state is not None else self.state_dict()
        if deploy:
            state = {k: v for k, v in state.items() if not k.startswith(PROJECTOR_PREFIX)}
        state = {k: v.detach().contiguous().cpu() for k, v in state.items()}
        align = None if (deploy or self.align_cfg is None) else config_to_dict(self.align_cfg)
        model_cfg = dataclasses.replace(self.cfg, backbone=dataclasses.replace(self.cfg.backbone, weights=None))
        meta = {"format": POLICY_FORMAT, "model": config_to_dict(model_cfg), "align": align, **(extra or {})}
        self.backbone.hf_config.save_pretrained(str(folder / "backbone"))
        self.backbone.tokenizer.save_pretrained(str(folder / "backbone"))
        atomic_write(folder / "model.safetensors", lambda tmp: save_file(state, str(tmp)),
                     sum(t.numel() * t.element_size() for t in state.values()))
        tmp = folder / "policy.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2))
        tmp.replace(folder / "policy.json")
        backbone = [p for p in sorted((folder / "backbone").rglob("*")) if p.is_file()]
        integrity.record(folder, [folder / "model.safetensors", folder / "policy.json", *backbone])
        return folder

    @classmethod
    def from_pretrained(cls, folder: str | Path, device: str | torch.device = "cpu") -> QwenGR00T:
        folder = Path(folder)
        meta_path = folder / "policy.json"
        if not meta_path.is_file():
            raise ConfigError(f"'{folder}' is not a policy folder (no policy.json); pass a folder written by thaw export")
        integrity.verify(meta_path, folder, "policy metadata")
        meta = read_json_file(meta_path, "policy metadata")
        if meta.get("format") != POLICY_FORMAT:
            raise ConfigError(f"'{meta_path}' has format {meta.get('format')!r}, expected {POLICY_FORMAT!r}")
        cfg = from_dict(ModelConfig, meta["model"], "model")
        align = from_dict(AlignConfig, meta["align"], "align") if meta.get("align") else None
        for path in sorted((folder / "backbone").rglob("*")):
            if path.is_file():
                integrity.verify(path, folder, "policy backbone file")
        integrity.verify(folder / "model.safetensors", folder, "policy weights")
        with parameters_on_meta():  # no random init: the saved tensors become the parameters
            policy = cls(_backbone_from_folder(folder / "backbone", cfg), cfg, align)
        assign_saved(policy, folder / "model.safetensors", "policy weights")
        check_finite(policy.state_dict(), folder / "model.safetensors", "policy weights")
        return policy.to(device).eval()


def check_finite(state: dict[str, torch.Tensor], path: str | Path, what: str) -> None:
    """Refuse weights holding NaN or inf: they would evaluate to a normal-looking record."""
    for key, tensor in state.items():
        if not tensor.is_floating_point() or tensor.is_meta:
            continue
        # a NaN or inf anywhere makes the sum non-finite; the sum allocates nothing the size of the
        # tensor (isfinite on the whole would add several bytes per weight to the load's peak)
        flat = tensor.detach().reshape(-1)
        if bool(torch.isfinite(flat.sum())):
            continue
        # a non-finite sum may be an overflow of finite values (float16): count exactly, in slices
        bad = sum(int((~torch.isfinite(part)).sum()) for part in flat.split(1 << 12))
        if bad:
            raise ThawError(f"{what} '{path}': tensor '{key}' holds {bad} non-finite values (NaN or inf); "
                            "it is not a usable result: retrain or restore it")


def _backbone_from_folder(folder: Path, cfg: ModelConfig) -> VLBackbone:
    from transformers import AutoTokenizer

    from harness.models.architectures import family
    from harness.models.backbone import DTYPES

    config_cls, model_cls = family(cfg.backbone.family).classes()
    try:  # a damaged config.json or tokenizer.json of a folder written before digests were kept
        hf_config = config_cls.from_pretrained(str(folder))
        model = model_cls._from_config(hf_config, dtype=DTYPES[cfg.backbone.dtype])
        tokenizer = AutoTokenizer.from_pretrained(str(folder))
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
        reason = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise ThawError(f"policy backbone '{folder}' (config.json / tokenizer files) cannot be loaded ({reason}); "
                        "it is damaged: restore or re-export it") from None
    return VLBackbone.from_hf(model, tokenizer, cfg)
