"""The vision-language backbone: a `transformers` model, its tokenizer and image processor.

`VLBackbone.encode` turns per-view images and instructions into the model's inputs (one
framed image-placeholder run per view, then the instruction, padded to a batch);
`VLBackbone.forward` runs ONE prefill and returns the hidden states the caller asks for.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from harness.config_schema import ModelConfig
from harness.errors import ConfigError
from harness.models.architectures import Family, build_hf_config, family
from harness.models.pixels import BatchedPixels
from harness.models.positions import mrope_position_ids
from harness.models.spans import view_token_masks
from harness.models.tokenizer import PAD_TOKEN, build_byte_tokenizer, special_ids
from harness.models.vision_attention import batch_equal_images
from harness.models.vision_inputs import VisionInputs

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
DEPTH_FRACTIONS = {"1/3": 1 / 3, "1/2": 1 / 2, "2/3": 2 / 3, "final": 1.0}


def resolve_layer(layer: int | str, num_layers: int, field: str) -> int:
    """Index into `hidden_states` (0 = embeddings, num_layers = final) for an index or depth fraction."""
    if isinstance(layer, str):
        if layer not in DEPTH_FRACTIONS:
            raise ConfigError(f"{field} must be an integer or one of {', '.join(DEPTH_FRACTIONS)}, got '{layer}'")
        return round(DEPTH_FRACTIONS[layer] * num_layers)
    index = layer + num_layers + 1 if layer < 0 else layer
    if not 0 <= index <= num_layers:
        raise ConfigError(
            f"{field}={layer} is out of range: this backbone has {num_layers} layers "
            f"(use 0..{num_layers}, a negative index, or a depth fraction like 1/2)"
        )
    return index


def _load_tokenizer(folder: Path, fam: Family):
    from transformers import AutoTokenizer

    try:
        return AutoTokenizer.from_pretrained(str(folder))
    except (OSError, ValueError):
        # a weights folder without tokenizer files: the byte tokenizer keeps it usable
        return build_byte_tokenizer([PAD_TOKEN, *fam.special_tokens])


class VLBackbone(nn.Module):
    """A base VL model (no LM head) plus everything needed to feed it."""

    def __init__(self, vlm: nn.Module, hf_config, tokenizer, cfg: ModelConfig):
        super().__init__()
        self.vlm = vlm
        self.hf_config = hf_config
        self.tokenizer = tokenizer
        self.cfg = cfg
        self.family = family(cfg.backbone.family)
        try:
            self.ids = special_ids(tokenizer, self.family.special_tokens[:3])
        except KeyError as exc:
            raise ConfigError(
                f"the tokenizer of model.backbone.weights lacks the {self.family.name} special token {exc}"
            ) from None
        self.image_token_id = self.ids[self.family.image_token]
        self.pad_token_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0
        self.processor = self.family.image_processor(hf_config, cfg.backbone.image_mean, cfg.backbone.image_std)
        self.pixels = BatchedPixels(self.processor, self.family.patch_grid)  # the processor, batched
        self.vision_inputs = VisionInputs(_vision_tower(vlm))  # grid-derived tower inputs, once per grid
        text = hf_config.text_config
        self.num_layers = int(text.num_hidden_layers)
        self.hidden_size = int(text.hidden_size)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def build(cls, cfg: ModelConfig, dtype: str | None = None) -> VLBackbone:
        """From `cfg.backbone.weights` (a local folder) or, if unset, the named architecture.

        `dtype` overrides `model.backbone.dtype` (the deployment dtype): training builds its
        float32 master weights this way."""
        bb = cfg.backbone
        fam = family(bb.family)
        _, model_cls = fam.classes()
        dtype = DTYPES[dtype or bb.dtype]
        if bb.weights is not None:
            folder = Path(os.path.expanduser(bb.weights))
            if not (folder / "config.json").is_file():
                raise ConfigError(
                    f"model.backbone.weights: '{folder}' is not a model folder (expected config.json and "
                    f"*.safetensors written by save_pretrained); set it to a local folder or null for random weights"
                )
            model = model_cls.from_pretrained(str(folder), dtype=dtype)
            tokenizer = _load_tokenizer(folder, fam)
            hf_config = model.config
        else:
            tokenizer = build_byte_tokenizer([PAD_TOKEN, *fam.special_tokens])
            ids = special_ids(tokenizer, fam.special_tokens)
            hf_config = build_hf_config(fam.name, bb.arch, ids, cfg.image_size)
            model = model_cls._from_config(hf_config, dtype=dtype)
        return cls.from_hf(model, tokenizer, cfg)

    @classmethod
    def from_hf(cls, model: nn.Module, tokenizer, cfg: ModelConfig) -> VLBackbone:
        vlm = model.model  # the base model; the LM head is not used by a policy
        multiple = family(cfg.backbone.family).image_multiple(model.config)
        if cfg.image_size % multiple:
            raise ConfigError(f"model.image_size={cfg.image_size} must be a multiple of {multiple} for "
                              f"{cfg.backbone.family} (its patch grid), e.g. {max(multiple, cfg.image_size // multiple * multiple)}")
        if cfg.backbone.gradient_checkpointing:  # activations recomputed per decoder layer in backward
            # transformers 5 renamed the switch; its older 5.x releases only have the first name
            enable = getattr(model, "activation_checkpointing_enable", None) or model.gradient_checkpointing_enable
            enable()
        if cfg.backbone.freeze_vision:
            for p in _vision_tower(vlm).parameters():
                p.requires_grad_(False)
        batch_equal_images(vlm)  # a batch's same-size views attended in one call, not image by image
        return cls(vlm, model.config, tokenizer, cfg)

    # ---- inputs -----------------------------------------------------------------------------
    def tokens_per_view(self, grid_thw: torch.Tensor | None) -> list[int]:
        return self.family.image_token_counts(self.hf_config, grid_thw, 0 if grid_thw is None else len(grid_thw))

    def encode(self, images: torch.Tensor | np.ndarray, instructions: list[str]) -> dict[str, torch.Tensor]:
        """images: uint8 [B, V, H, W, 3]; instructions: B strings -> model inputs (CPU tensors)."""
        images = images.cpu() if torch.is_tensor(images) else torch.from_numpy(np.asarray(images))
        B, V = images.shape[:2]
        if V != len(self.cfg.views):
            raise ValueError(f"got {V} views per sample, model.views names {len(self.cfg.views)}")
        enc = self.pixels(images.reshape(B * V, *images.shape[2:]))  # sample-major, views in order
        grid = enc.get("image_grid_thw")
        counts = self.family.image_token_counts(self.hf_config, grid, B * V)
        # split_special_tokens: an instruction is text, whatever it spells; "<|image_pad|>" typed in it
        # must not become an image placeholder (it would shift every view's token span, or fail the
        # forward of the whole batch it shares)
        text = self.tokenizer(list(instructions), add_special_tokens=False, truncation=True,
                              max_length=self.cfg.max_instruction_tokens, split_special_tokens=True)["input_ids"]
        start, end = self.ids[self.family.start_token], self.ids[self.family.end_token]
        rows = []
        for b in range(B):
            row: list[int] = []
            for v in range(V):
                row += [start] + [self.image_token_id] * counts[b * V + v] + [end]
            rows.append(row + list(text[b]))
        length = max(len(r) for r in rows)
        input_ids = torch.full((B, length), self.pad_token_id, dtype=torch.long)
        attention = torch.zeros((B, length), dtype=torch.long)
        for b, row in enumerate(rows):
            sl = slice(length - len(row), length) if self.cfg.padding_side == "left" else slice(0, len(row))
            input_ids[b, sl] = torch.tensor(row)
            attention[b, sl] = 1
        inputs = {"input_ids": input_ids, "attention_mask": attention, "pixel_values": enc["pixel_values"]}
        if self.family.explicit_positions:  # positions from 0 at each row's first real token
            inputs["position_ids"] = (attention.cumsum(1) - 1).clamp_min(0)
        if grid is not None:
            inputs["image_grid_thw"] = grid
            # multimodal RoPE positions, vectorised over the batch (transformers loops over rows)
            merge = int(self.hf_config.vision_config.spatial_merge_size)
            inputs["position_ids"] = mrope_position_ids(attention, [(int(g[1]) // merge, int(g[2]) // merge)
                                                                   for g in grid[:V]])
            # 1 marks image positions; required with image_grid_thw for multimodal RoPE
            inputs["mm_token_type_ids"] = (input_ids == self.image_token_id).long()
            inputs.update(self.vision_inputs(grid))
        return inputs

    def view_masks(self, input_ids: torch.Tensor) -> torch.Tensor:
        return view_token_masks(input_ids, self.image_token_id, len(self.cfg.views))

    # ---- forward ----------------------------------------------------------------------------
    def forward(self, inputs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """One prefill; returns all hidden states (index 0 = embeddings, -1 = final layer)."""
        dtype = next(self.vlm.parameters()).dtype
        kwargs = dict(inputs)
        kwargs["pixel_values"] = kwargs["pixel_values"].to(dtype)
        out = self.vlm(**kwargs, output_hidden_states=True, use_cache=False, return_dict=True)
        return out.hidden_states


def _vision_tower(vlm: nn.Module) -> nn.Module:
    for name in ("visual", "vision_tower"):
        if hasattr(vlm, name):
            return getattr(vlm, name)
    raise AttributeError(f"{type(vlm).__name__} has no vision tower attribute")


def save_random_backbone(family_name: str, arch: str, out_dir: str | Path, image_size: int = 64, seed: int = 0,
                         width: int | None = None) -> Path:
    """Write a random-weight backbone folder (model + tokenizer) loadable with `from_pretrained`.

    Used by tests and by anyone who wants to try the weights-folder path without a download.
    """
    fam = family(family_name)
    _, model_cls = fam.classes()
    tokenizer = build_byte_tokenizer([PAD_TOKEN, *fam.special_tokens])
    hf_config = build_hf_config(fam.name, arch, special_ids(tokenizer, fam.special_tokens), image_size, width)
    torch.manual_seed(seed)
    model = model_cls._from_config(hf_config)
    out = Path(out_dir)
    model.save_pretrained(str(out))
    tokenizer.save_pretrained(str(out))
    return out
