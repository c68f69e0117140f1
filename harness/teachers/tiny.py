"""Random-weight tiny teacher folders in each teacher's real on-disk layout (tests, demos, no download)."""

from __future__ import annotations

from pathlib import Path

import torch

from harness.errors import ThawError


def save_tiny_teacher(name: str, out: str | Path, image_size: int = 64, seed: int = 0, dim: int | None = None,
                      text_encoder: bool = False, state_dim: int | None = None) -> Path:
    """`dim`: the per-view feature width D_t the teacher gives (None: its tiny default), so a dry run
    caches features exactly as wide as the paper's teacher gives them. `text_encoder`: give Fast-WAM a
    tiny umT5 text encoder and tokenizer (without one it reads a zero text token, and says so).
    `state_dim`: V-JEPA2-AC's robot-state width, as if post-trained on a dataset with that state
    (None: the published 7, its action width)."""
    out = Path(out)
    torch.manual_seed(seed)
    folder = _save(name, out, image_size, seed, dim, text_encoder, state_dim)
    from harness import integrity

    # every file the folder holds, as `thaw teacher train` records its own: a reader (cache build, a
    # sweep's cache stage) refuses one changed afterwards
    integrity.record_tree(folder)
    return folder


def _save(name: str, out: Path, image_size: int, seed: int, dim: int | None, text_encoder: bool,
          state_dim: int | None) -> Path:
    if name == "cosmos3-nano":
        from harness.models.backbone import save_random_backbone

        return save_random_backbone("qwen3_vl", "tiny", out, image_size=image_size, seed=seed, width=dim)
    if name == "vjepa2-ac":
        from transformers import VJEPA2Config, VJEPA2Model

        from harness.teachers.vjepa2_ac import ACPredictor, ACPredictorConfig, save_released

        # the encoder as `transformers` saves it; its own mask predictor is not read by the teacher
        cfg = VJEPA2Config(crop_size=image_size, frames_per_clip=2, patch_size=16, tubelet_size=2, hidden_size=32,
                           num_attention_heads=2, num_hidden_layers=2, mlp_ratio=2.0, pred_hidden_size=16,
                           pred_num_attention_heads=2, pred_num_hidden_layers=1, num_pooler_layers=1)
        VJEPA2Model(cfg).save_pretrained(str(out))
        # the AC predictor in the released layout: 7-D actions and states, the published 16 heads where the
        # width allows heads of >= 6 dims (3-D rotary positions), else 2
        width = dim or 24
        heads = 16 if width % 16 == 0 and width // 16 >= 6 else 2
        pc = ACPredictorConfig(embed_dim=32, width=width, depth=2, mlp_hidden=2 * width, action_dim=7,
                               num_heads=heads, img_size=image_size, patch_size=16, state_dim=state_dim)
        save_released(ACPredictor(pc), out)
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
        if text_encoder:
            _save_tiny_umt5(out, width=16)
        return out
    raise ThawError(f"no tiny config for teacher '{name}' (thaw-wm/thaw-control come from `thaw teacher train`)")


# a word-level vocabulary is enough for a random-weight encoder: the words of robot instructions
WORDS = ("pick up put place the a on in into of to and open close turn push pull stack move cube block bowl plate "
         "drawer cabinet door red green blue black white yellow left right top bottom front back it").split()


def _save_tiny_umt5(out: Path, width: int) -> None:
    """`text_encoder/` (transformers UMT5EncoderModel) and `tokenizer/`, as the Wan pipelines keep them."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, UMT5Config, UMT5EncoderModel

    vocab = {w: i for i, w in enumerate(["<pad>", "</s>", "<unk>", *WORDS])}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>",
                            model_max_length=512).save_pretrained(str(out / "tokenizer"))
    cfg = UMT5Config(vocab_size=len(vocab), d_model=width, d_kv=8, d_ff=32, num_layers=2, num_heads=2,
                     relative_attention_num_buckets=8, pad_token_id=0, eos_token_id=1, decoder_start_token_id=0)
    UMT5EncoderModel(cfg).save_pretrained(str(out / "text_encoder"))
