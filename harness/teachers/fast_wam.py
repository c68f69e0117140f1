"""Fast-WAM teacher: a Wan2.2-style video DiT (diffusers `WanTransformer3DModel` + `AutoencoderKLWan`),
the hidden state of the frame-0 tokens after block `layer`, mean-pooled per view (paper: Wan2.2-TI2V-5B,
layer 15 of 30, D_t = 3072).

Folder layout (diffusers): `<weights>/transformer/` and `<weights>/vae/`, and, as the Wan pipelines
keep them, `<weights>/text_encoder/` (umT5) with `<weights>/tokenizer/`. Each view's current frame
is encoded by the VAE (the posterior mode, so no sampling) into one latent frame, normalised by the
VAE's latents mean/std, and run through the DiT at timestep 0 (the TI2V convention: the conditioning
frame is clean), cross-attending to the instruction encoded as the Wan pipelines encode a prompt
(padded to 512 tokens, the padding zeroed). A folder without a text encoder gets a single zero text
token instead, and `info.text` says so ("none (zero token)"), which the cache's fingerprint and
`thaw cache info` show. Fast-WAM's action expert is not part of `diffusers` and is not read (the
paper reads the video expert).
"""

from __future__ import annotations

from pathlib import Path

import torch

from harness.errors import ThawError
from harness.teachers.base import Teacher, TeacherInfo, as_tensor, weights_digest

TEXT_TOKENS = 512  # the Wan pipelines' max_sequence_length
NO_TEXT = "none (zero token)"


class FastWAMTeacher(Teacher):
    def __init__(self, transformer, vae, layer: int, digest: str, name: str = "fast-wam", text_encoder=None,
                 tokenizer=None):
        self.transformer, self.vae = transformer.eval(), vae.eval()
        self.text_encoder = text_encoder.eval() if text_encoder is not None else None
        self.tokenizer = tokenizer
        n = len(transformer.blocks)
        if not 1 <= layer <= n:
            raise ThawError(f"teacher.layer={layer} is out of range: this DiT has {n} blocks (use 1..{n})")
        self.layer = layer
        cfg = transformer.config
        if text_encoder is not None and int(text_encoder.config.d_model) != int(cfg.text_dim):
            raise ThawError(f"the text encoder is {text_encoder.config.d_model} wide but the DiT reads "
                            f"{cfg.text_dim}-wide text: not one Wan model")
        text = NO_TEXT if text_encoder is None else f"{type(text_encoder).__name__}, {TEXT_TOKENS} tokens"
        self.info = TeacherInfo(name=name, layer=layer, dim=int(cfg.num_attention_heads * cfg.attention_head_dim),
                                weights=digest, text=text)

    @classmethod
    def from_pretrained(cls, folder: str | Path, layer: int | str = 15) -> FastWAMTeacher:
        try:
            from diffusers import AutoencoderKLWan, WanTransformer3DModel
        except ImportError:
            from harness.cli.extras import install_line

            raise ThawError(f"the fast-wam teacher needs diffusers: {install_line('teachers')}") from None
        folder = Path(folder).expanduser()
        for sub in ("transformer", "vae"):
            if not (folder / sub / "config.json").is_file():
                raise ThawError(f"'{folder}' is not a Wan folder: expected {sub}/config.json (diffusers layout)")
        if not isinstance(layer, int):
            raise ThawError(f"fast-wam reads a block index (1..num_layers), got layer '{layer}'")
        transformer = WanTransformer3DModel.from_pretrained(str(folder / "transformer"))
        vae = AutoencoderKLWan.from_pretrained(str(folder / "vae"))
        text_encoder = tokenizer = None
        if (folder / "text_encoder" / "config.json").is_file():
            from transformers import AutoTokenizer, UMT5EncoderModel

            if not (folder / "tokenizer").is_dir():
                raise ThawError(f"'{folder}' has text_encoder/ but no tokenizer/ (the Wan layout keeps both)")
            text_encoder = UMT5EncoderModel.from_pretrained(str(folder / "text_encoder"))
            tokenizer = AutoTokenizer.from_pretrained(str(folder / "tokenizer"))
        return cls(transformer, vae, layer, weights_digest(folder), text_encoder=text_encoder, tokenizer=tokenizer)

    def text(self, instructions: list[str], views: int, like: torch.Tensor) -> torch.Tensor:
        """[B * views, L, text_dim]: the instruction of each sample, once per view."""
        if self.text_encoder is None:
            return like.new_zeros(len(instructions) * views, 1, self.transformer.config.text_dim)
        tok = self.tokenizer([" ".join(str(t).split()) for t in instructions], padding="max_length",
                             max_length=TEXT_TOKENS, truncation=True, add_special_tokens=True,
                             return_attention_mask=True, return_tensors="pt")
        mask = tok.attention_mask.to(like.device)
        hidden = self.text_encoder(tok.input_ids.to(like.device), mask).last_hidden_state
        # as the Wan pipelines do: what lies past each prompt's length is zeros, not padding embeddings
        hidden = hidden * mask[..., None].to(hidden.dtype)
        return hidden.to(like.dtype).repeat_interleave(views, dim=0)

    def latents(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 [N, H, W, 3] -> normalised latents [N, z, 1, h, w]."""
        dtype = next(self.vae.parameters()).dtype
        x = images.to(dtype).div(127.5).sub(1.0).movedim(-1, 1).unsqueeze(2)  # [N, 3, 1, H, W] in [-1, 1]
        z = self.vae.encode(x).latent_dist.mode()
        mean = torch.tensor(self.vae.config.latents_mean, device=z.device, dtype=z.dtype).view(1, -1, 1, 1, 1)
        std = torch.tensor(self.vae.config.latents_std, device=z.device, dtype=z.dtype).view(1, -1, 1, 1, 1)
        return (z - mean) / std

    def _features(self, batch):
        images = as_tensor(batch["images"])
        B, V = images.shape[:2]
        z = self.latents(images.flatten(0, 1))
        p_t, p_h, p_w = self.transformer.config.patch_size
        if z.shape[-2] % p_h or z.shape[-1] % p_w:
            raise ThawError(f"frames of {tuple(images.shape[2:4])} give a latent grid {tuple(z.shape[-2:])} "
                            f"not divisible by the DiT patch {p_h}x{p_w}")
        frame0_tokens = (z.shape[-2] // p_h) * (z.shape[-1] // p_w)
        text = self.text(list(batch.get("instruction") or [""] * B), V, z)
        captured = []
        block = self.transformer.blocks[self.layer - 1]
        hook = block.register_forward_hook(lambda mod, args, out: captured.append(out))
        try:
            self.transformer(hidden_states=z, timestep=torch.zeros(z.shape[0], dtype=torch.long, device=z.device),
                             encoder_hidden_states=text, return_dict=False)
        finally:
            hook.remove()
        hidden = captured[0]  # [N, frames * h * w, D], tokens in (frame, h, w) order
        return hidden[:, :frame0_tokens].float().mean(dim=1).view(B, V, -1)
