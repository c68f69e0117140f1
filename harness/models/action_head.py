"""GR00T-style flow-matching action expert.

A small DiT over [state token, K action tokens]: each block self-attends over those tokens,
cross-attends to the backbone's hidden states, and is modulated by the flow time (adaLN).
It predicts the flow velocity d a^tau / d tau = eps - a (paper convention: tau = 1 is noise).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from harness.config_schema import HeadConfig


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of tau in [0, 1] (scaled to [0, 1000] as diffusion models do)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    angles = 1000.0 * tau.float().unsqueeze(-1) * freqs
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class DiTBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False)
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm3 = nn.LayerNorm(dim, elementwise_affine=False)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim))
        # adaLN-zero: shift/scale/gate for self-attention and MLP from the time embedding
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x, cond, context, context_pad):
        s1, b1, g1, s2, b2, g2 = self.ada(cond).unsqueeze(1).chunk(6, dim=-1)
        h = self.norm1(x) * (1 + s1) + b1
        x = x + g1 * self.self_attn(h, h, h, need_weights=False)[0]
        h = self.norm2(x)
        x = x + self.cross_attn(h, context, context, key_padding_mask=context_pad, need_weights=False)[0]
        h = self.norm3(x) * (1 + s2) + b2
        return x + g2 * self.mlp(h)


class FlowActionHead(nn.Module):
    def __init__(self, cfg: HeadConfig, context_dim: int):
        super().__init__()
        self.cfg = cfg
        d = cfg.hidden
        self.context_proj = nn.Sequential(nn.LayerNorm(context_dim), nn.Linear(context_dim, d))
        self.state_encoder = nn.Sequential(nn.Linear(cfg.state_dim, d), nn.GELU(), nn.Linear(d, d))
        self.action_encoder = nn.Linear(cfg.action_dim, d)
        self.position = nn.Parameter(torch.zeros(1, cfg.chunk + 1, d))
        nn.init.normal_(self.position, std=0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(DiTBlock(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.layers))
        self.out_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, cfg.action_dim)

    def encode_context(self, hidden: torch.Tensor) -> torch.Tensor:
        """Project backbone hidden states once; reused by every flow step at inference."""
        return self.context_proj(hidden.float())

    def forward(self, noisy_actions, tau, state, context, context_mask) -> torch.Tensor:
        """Velocity for noisy actions [B, K, A] at flow time tau [B] -> [B, K, A].

        context: projected backbone states [B, L, d]; context_mask: 1 at real tokens [B, L].
        """
        d = self.cfg.hidden
        cond = self.time_mlp(time_embedding(tau, d))
        tokens = torch.cat([self.state_encoder(state.float()).unsqueeze(1),
                            self.action_encoder(noisy_actions.float())], dim=1)
        x = tokens + self.position
        pad = context_mask == 0
        for block in self.blocks:
            x = block(x, cond, context, pad)
        return self.out(self.out_norm(x[:, 1:]))


GR00T_NOISE_S = 0.999  # GR00T's flow-time cutoff ("noise_s")


def sample_tau(cfg: HeadConfig, batch: int, generator: torch.Generator | None, device) -> torch.Tensor:
    """Training flow times in the paper convention (tau = 1 is pure noise)."""
    if cfg.time_sampling == "uniform":
        return torch.rand(batch, generator=generator, device=device)
    # GR00T's data-time (t = 1 at data) is t = (s - u) / s with u ~ Beta(alpha, beta), s = 0.999:
    # the Beta draw sits on the noise side, so E[t] ~ 0.40 and E[tau] = E[1 - t] ~ 0.60 for (1.5, 1).
    # u is drawn through two Gammas so it follows `generator` (Distribution.sample cannot); tau is
    # clipped at 1 (GR00T's t reaches -0.001 when u > s).
    g1 = torch._standard_gamma(torch.full((batch,), cfg.beta_alpha, device=device), generator=generator)
    g2 = torch._standard_gamma(torch.full((batch,), cfg.beta_beta, device=device), generator=generator)
    t = (GR00T_NOISE_S - g1 / (g1 + g2)) / GR00T_NOISE_S
    return (1.0 - t).clamp(max=1.0)


def flow_interpolant(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """a^tau = tau * eps + (1 - tau) * a."""
    t = tau.view(-1, *([1] * (actions.dim() - 1)))
    return t * noise + (1 - t) * actions
