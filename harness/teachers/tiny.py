"""Random-weight tiny teacher folders in each teacher's real on-disk layout (tests, demos, no download)."""

from __future__ import annotations

from pathlib import Path

import torch

from harness.errors import ThawError


def save_tiny_teacher(name: str, out: str | Path, image_size: int = 64, seed: int = 0, dim: int | None = None) -> Path:
    """`dim`: the per-view feature width D_t the teacher gives (None: its tiny default), so a dry run
    caches features exactly as wide as the paper's teacher gives them."""
    out = Path(out)
    torch.manual_seed(seed)
    if name == "cosmos3-nano":
        from harness.models.backbone import save_random_backbone

        return save_random_backbone("qwen3_vl", "tiny", out, image_size=image_size, seed=seed, width=dim)
    if name == "vjepa2-ac":
        from transformers import VJEPA2Config, VJEPA2Model

        cfg = VJEPA2Config(crop_size=image_size, frames_per_clip=4, patch_size=16, tubelet_size=2, hidden_size=32,
                           num_attention_heads=2, num_hidden_layers=2, mlp_ratio=2.0, pred_hidden_size=dim or 24,
                           pred_num_attention_heads=2, pred_num_hidden_layers=2, num_pooler_layers=1)
        VJEPA2Model(cfg).save_pretrained(str(out))
        return out
    if name == "fast-wam":
        from diffusers import AutoencoderKLWan, WanTransformer3DModel

        z = 8
        # Wan2.2-style VAE: residual blocks on 2x2-patchified pixels (12 channels), 8x spatial overall here
        AutoencoderKLWan(base_dim=8, z_dim=z, dim_mult=[1, 2, 2], num_res_blocks=1, temperal_downsample=[False, False],
                         is_residual=True, in_channels=12, out_channels=12, patch_size=2, scale_factor_spatial=8,
                         latents_mean=[0.0] * z, latents_std=[1.0] * z).save_pretrained(str(out / "vae"))
        # two heads: the DiT's inner width is D_t; at a paper width, two blocks keep it under 1 GB
        head_dim = (dim or 32) // 2
        WanTransformer3DModel(patch_size=(1, 1, 1), num_attention_heads=2, attention_head_dim=head_dim, in_channels=z,
                              out_channels=z, text_dim=16, freq_dim=32, ffn_dim=64, num_layers=4 if dim is None else 2,
                              rope_max_seq_len=64).save_pretrained(str(out / "transformer"))
        return out
    raise ThawError(f"no tiny config for teacher '{name}' (thaw-wm/thaw-control come from `thaw teacher train`)")
