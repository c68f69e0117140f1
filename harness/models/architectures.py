"""Backbone families and their named architectures (for building from a config).

A family says which `transformers` classes implement it and which special tokens frame a
view's image placeholder run. An architecture is a set of config dimensions: `tiny` for tests
and CPU runs, and the paper's student sizes (dimensions as released) for random-weight
benchmarks. Real weights are loaded from a local folder instead (see `harness.models.backbone`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from harness.errors import ConfigError


@dataclass(frozen=True)
class Family:
    name: str
    config_class: str
    model_class: str
    start_token: str
    end_token: str
    image_token: str
    extra_tokens: tuple[str, ...] = ()
    # Qwen-VL families: a view's image-token count follows its patch grid (image_grid_thw) and the
    # LM places tokens by multimodal RoPE. InternVL: a fixed image_seq_length per view, and its
    # Qwen2 LM needs explicit position ids (else left padding shifts every position of a short row)
    patch_grid: bool = True

    @property
    def special_tokens(self) -> list[str]:
        return [self.start_token, self.end_token, self.image_token, *self.extra_tokens]

    @property
    def explicit_positions(self) -> bool:
        return not self.patch_grid

    def image_token_counts(self, hf_config, grid_thw, n_images: int) -> list[int]:
        """Image placeholder tokens per view image, in input order."""
        if not self.patch_grid:
            return [int(hf_config.image_seq_length)] * n_images
        merge = int(hf_config.vision_config.spatial_merge_size)
        return [int(g.prod()) // merge**2 for g in grid_thw]

    def image_multiple(self, hf_config) -> int:
        """The side a view's pixels must be a multiple of: patch x spatial merge (Qwen-VL), patch x the
        2x2 pixel shuffle (InternVL). Any other size is resized or cropped by the processor, so the
        model would not see the configured resolution."""
        vc = hf_config.vision_config
        patch = vc.patch_size[0] if isinstance(vc.patch_size, list | tuple) else vc.patch_size
        return int(patch) * (int(vc.spatial_merge_size) if self.patch_grid else 2)

    def token_id_config(self, ids: dict[str, int]) -> dict[str, int]:
        """The special-token ids the transformers config of this family names."""
        if not self.patch_grid:
            return {"image_token_id": ids[self.image_token]}
        return {"image_token_id": ids[self.image_token], "video_token_id": ids["<|video_pad|>"],
                "vision_start_token_id": ids[self.start_token], "vision_end_token_id": ids[self.end_token]}

    def image_processor(self, hf_config, image_mean, image_std):
        """The PIL image processor of this family (torchvision is unavailable beside the CPU torch)."""
        if not self.patch_grid:
            from transformers import GotOcr2ImageProcessorPil

            size = hf_config.vision_config.image_size
            size = size[0] if isinstance(size, list | tuple) else size
            return GotOcr2ImageProcessorPil(size={"height": size, "width": size}, crop_to_patches=False,
                                            image_mean=list(image_mean), image_std=list(image_std))
        from transformers import Qwen2VLImageProcessorPil

        vc = hf_config.vision_config
        return Qwen2VLImageProcessorPil(
            patch_size=vc.patch_size, temporal_patch_size=vc.temporal_patch_size, merge_size=vc.spatial_merge_size,
            image_mean=list(image_mean), image_std=list(image_std),
            # small bounds so views are never resized away from the configured resolution
            size={"shortest_edge": 32 * 32, "longest_edge": 4096 * 4096},
        )

    def classes(self):
        import transformers

        return getattr(transformers, self.config_class), getattr(transformers, self.model_class)


FAMILIES: dict[str, Family] = {
    "qwen3_vl": Family("qwen3_vl", "Qwen3VLConfig", "Qwen3VLForConditionalGeneration",
                       "<|vision_start|>", "<|vision_end|>", "<|image_pad|>", ("<|video_pad|>",)),
    "qwen3_5": Family("qwen3_5", "Qwen3_5Config", "Qwen3_5ForConditionalGeneration",
                      "<|vision_start|>", "<|vision_end|>", "<|image_pad|>", ("<|video_pad|>",)),
    "internvl": Family("internvl", "InternVLConfig", "InternVLForConditionalGeneration",
                       "<img>", "</img>", "<IMG_CONTEXT>", patch_grid=False),
}


def family(name: str) -> Family:
    if name not in FAMILIES:
        raise ConfigError(f"model.backbone.family '{name}' is not supported; choose one of {', '.join(FAMILIES)}")
    return FAMILIES[name]


def _qwen_vision(**kw: Any) -> dict[str, Any]:
    base = dict(patch_size=16, temporal_patch_size=2, spatial_merge_size=2, num_position_embeddings=2304)
    return {**base, **kw}


# Each entry: family -> arch -> function(specials: token->id, image_size) -> config kwargs.
def _qwen3_vl_tiny(ids, image_size):
    return dict(
        text_config=dict(vocab_size=_vocab(ids), hidden_size=64, intermediate_size=128, num_hidden_layers=4,
                         num_attention_heads=4, num_key_value_heads=2, head_dim=16, max_position_embeddings=4096,
                         # head_dim 16 -> 8 rotary frequencies; mrope_section must sum to 8
                         rope_parameters=dict(rope_type="default", rope_theta=5e6, mrope_section=[4, 2, 2],
                                              mrope_interleaved=True)),
        vision_config=_qwen_vision(depth=2, hidden_size=64, intermediate_size=128, num_heads=4, out_hidden_size=64,
                                   num_position_embeddings=256, deepstack_visual_indexes=[0, 1]),
    )


def _qwen3_vl_4b(ids, image_size):
    return dict(
        text_config=dict(vocab_size=151936, hidden_size=2560, intermediate_size=9728, num_hidden_layers=36,
                         num_attention_heads=32, num_key_value_heads=8, head_dim=128, max_position_embeddings=262144,
                         tie_word_embeddings=True,
                         rope_parameters=dict(rope_type="default", rope_theta=5e6, mrope_section=[24, 20, 20],
                                              mrope_interleaved=True)),
        vision_config=_qwen_vision(depth=24, hidden_size=1024, intermediate_size=4096, num_heads=16,
                                   out_hidden_size=2560, deepstack_visual_indexes=[5, 11, 17]),
        tie_word_embeddings=True,
    )


def _qwen3_5_tiny(ids, image_size):
    return dict(
        text_config=dict(vocab_size=_vocab(ids), hidden_size=64, intermediate_size=128, num_hidden_layers=4,
                         num_attention_heads=4, num_key_value_heads=2, head_dim=32,
                         # 4 layers -> three linear-attention layers then one full-attention layer
                         linear_num_key_heads=2, linear_num_value_heads=4, linear_key_head_dim=16,
                         linear_value_head_dim=16, linear_conv_kernel_dim=4, max_position_embeddings=4096,
                         # rotary dim 32 * 0.25 = 8 -> 4 frequencies; mrope_section sums to 4
                         rope_parameters=dict(rope_type="default", rope_theta=1e7, partial_rotary_factor=0.25,
                                              mrope_section=[2, 1, 1], mrope_interleaved=True)),
        vision_config=_qwen_vision(depth=2, hidden_size=64, intermediate_size=128, num_heads=4, out_hidden_size=64,
                                   num_position_embeddings=256),
    )


def _qwen3_5_0p8b(ids, image_size):
    return dict(
        text_config=dict(vocab_size=248320, hidden_size=1024, intermediate_size=3584, num_hidden_layers=24,
                         num_attention_heads=8, num_key_value_heads=2, head_dim=256,
                         linear_num_key_heads=16, linear_num_value_heads=16, linear_key_head_dim=128,
                         linear_value_head_dim=128, linear_conv_kernel_dim=4, max_position_embeddings=262144,
                         tie_word_embeddings=True,
                         rope_parameters=dict(rope_type="default", rope_theta=1e7, partial_rotary_factor=0.25,
                                              mrope_section=[11, 11, 10], mrope_interleaved=True)),
        vision_config=_qwen_vision(depth=12, hidden_size=768, intermediate_size=3072, num_heads=12,
                                   out_hidden_size=1024),
        tie_word_embeddings=True,
    )


def _internvl_tiny(ids, image_size):
    patch = 8
    return dict(
        vision_config=dict(hidden_size=64, num_hidden_layers=2, num_attention_heads=4, intermediate_size=128,
                           image_size=image_size, patch_size=patch),
        text_config=dict(model_type="qwen2", vocab_size=_vocab(ids), hidden_size=64, intermediate_size=128,
                         num_hidden_layers=4, num_attention_heads=4, num_key_value_heads=2),
        downsample_ratio=0.5,
        image_seq_length=(image_size // patch) ** 2 // 4,
    )


def _internvl_1b(ids, image_size):
    patch = 14
    return dict(
        vision_config=dict(hidden_size=1024, num_hidden_layers=24, num_attention_heads=16, intermediate_size=4096,
                           image_size=image_size, patch_size=patch),
        text_config=dict(model_type="qwen2", vocab_size=151674, hidden_size=896, intermediate_size=4864,
                         num_hidden_layers=24, num_attention_heads=14, num_key_value_heads=2,
                         rope_theta=1e6, tie_word_embeddings=True, max_position_embeddings=32768),
        downsample_ratio=0.5,
        image_seq_length=(image_size // patch) ** 2 // 4,
    )


def _vocab(ids: dict[str, int]) -> int:
    # room for the byte tokenizer and its specials, rounded up for tidy embedding shapes
    return (max(ids.values()) + 1 + 15) // 16 * 16


ARCHITECTURES = {
    "qwen3_vl": {"tiny": _qwen3_vl_tiny, "qwen3_vl_4b": _qwen3_vl_4b},
    "qwen3_5": {"tiny": _qwen3_5_tiny, "qwen3_5_0p8b": _qwen3_5_0p8b},
    "internvl": {"tiny": _internvl_tiny, "internvl_1b": _internvl_1b},
}


def build_hf_config(family_name: str, arch: str, ids: dict[str, int], image_size: int, width: int | None = None):
    """A transformers config for `arch`, with special token ids taken from the tokenizer.

    `width` overrides the text model's residual width (and the vision output that feeds it),
    keeping the heads and MLP as they are: a tiny model whose hidden states are as wide as a
    paper model's (a tiny teacher with the paper's D_t)."""
    fam = family(family_name)
    archs = ARCHITECTURES[fam.name]
    if arch not in archs:
        raise ConfigError(
            f"model.backbone.arch '{arch}' is not defined for family '{fam.name}'; choose one of {', '.join(archs)}"
        )
    kwargs = archs[arch](ids, image_size)
    if width is not None:
        if not fam.patch_grid:
            raise ConfigError("a width override is built for the Qwen-VL families only")
        kwargs["text_config"]["hidden_size"] = kwargs["vision_config"]["out_hidden_size"] = int(width)
    config_cls, _ = fam.classes()
    kwargs.update(fam.token_id_config(ids))
    return config_cls(**kwargs)
