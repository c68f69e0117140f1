"""GR00T-style flow-matching action expert.

A small DiT over [state token, K action tokens]: each block self-attends over those tokens,
cross-attends to the backbone's hidden states, and is modulated by the flow time (adaLN).
It predicts the flow velocity d a^tau / d tau = eps - a (paper convention: tau = 1 is noise).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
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

    def modulation(self, cond: torch.Tensor) -> torch.Tensor:
        """adaLN-zero's shift/scale/gate of the time embedding cond [..., d] -> [..., 6d]. A method, not a
        call of `ada` from outside, so a sharded block (FSDP) gathers its weights for it."""
        return self.ada(cond)

    def context_kv(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cross-attention keys and values of the backbone context [B, L, d] -> 2 x [B, heads, L, d/heads].

        They do not change between flow steps, so inference projects them once per prefill."""
        attn = self.cross_attn
        d = attn.embed_dim
        k = F.linear(context, attn.in_proj_weight[d:2 * d], attn.in_proj_bias[d:2 * d])
        v = F.linear(context, attn.in_proj_weight[2 * d:], attn.in_proj_bias[2 * d:])
        return _heads(k, attn.num_heads), _heads(v, attn.num_heads)

    def step(self, x, modulation, kv, attend):
        """`forward` for one flow step with its time modulation and the context's keys/values given.

        modulation: `ada(cond)` [B or 1, 6d]; kv: from `context_kv`; attend: bool [B, 1, 1, L], True at
        real context tokens. Same arithmetic as `forward` (up to float rounding of fused kernels)."""
        s1, b1, g1, s2, b2, g2 = modulation.unsqueeze(1).chunk(6, dim=-1)
        h = self.norm1(x) * (1 + s1) + b1
        x = x + g1 * self.self_attn(h, h, h, need_weights=False)[0]
        attn = self.cross_attn
        d = attn.embed_dim
        q = _heads(F.linear(self.norm2(x), attn.in_proj_weight[:d], attn.in_proj_bias[:d]), attn.num_heads)
        out = F.scaled_dot_product_attention(q, *kv, attn_mask=attend)
        x = x + attn.out_proj(out.transpose(1, 2).reshape(x.shape))
        h = self.norm3(x) * (1 + s2) + b2
        return x + g2 * self.mlp(h)


def _heads(t: torch.Tensor, heads: int) -> torch.Tensor:
    """[B, L, d] -> [B, heads, L, d / heads]."""
    B, L, d = t.shape
    return t.view(B, L, heads, d // heads).transpose(1, 2)


class FlowActionHead(nn.Module):
    block_type = DiTBlock  # what FSDP shards one by one (harness.train.fsdp)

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

    def velocities(self, state, context, context_mask, steps: int) -> Callable[[torch.Tensor, int], torch.Tensor]:
        """`velocity(x, i)`: `forward` at flow time tau = 1 - i / steps, as a function of x alone.

        What does not change between the steps of one integration is computed here once: the
        time modulation of every step (one batched MLP over the `steps` flow times, shared by the
        whole batch), the state token, and each block's cross-attention keys and values."""
        taus = torch.tensor([1.0 - i * (1.0 / steps) for i in range(steps)], device=context.device)
        cond = self.time_mlp(time_embedding(taus, self.cfg.hidden))  # [steps, d]
        modulation = [block.modulation(cond) for block in self.blocks]  # per block: [steps, 6d]
        kv = [block.context_kv(context) for block in self.blocks]
        attend = (context_mask != 0)[:, None, None, :]
        state_token = self.state_encoder(state.float()).unsqueeze(1)

        def velocity(x: torch.Tensor, i: int) -> torch.Tensor:
            h = torch.cat([state_token, self.action_encoder(x.float())], dim=1) + self.position
            for block, mod, block_kv in zip(self.blocks, modulation, kv, strict=True):
                h = block.step(h, mod[i:i + 1], block_kv, attend)
            return self.out(self.out_norm(h[:, 1:]))

        return velocity

    def integrate(self, x, state, context, context_mask, steps: int) -> torch.Tensor:
        """Euler from tau = 1 (noise x [B, K, A]) to tau = 0 in `steps` steps -> actions [B, K, A]."""
        velocity = self.velocities(state, context, context_mask, steps)
        dt = 1.0 / steps
        for i in range(steps):
            x = x - dt * velocity(x, i)
        return x


def sample_tau(cfg: HeadConfig, batch: int, generator: torch.Generator | None, device) -> torch.Tensor:
    """Training flow times in the paper convention (tau = 1 is pure noise)."""
    if cfg.time_sampling == "uniform":
        return torch.rand(batch, generator=generator, device=device)
    # GR00T's data-time (t = 1 at data) is t = (s - u) / s with u ~ Beta(alpha, beta), s = beta_s (0.999):
    # the Beta draw sits on the noise side, so E[t] ~ 0.40 and E[tau] = E[1 - t] ~ 0.60 for (1.5, 1).
    # u is drawn through two Gammas so it follows `generator` (Distribution.sample cannot); tau is
    # clipped at 1 (GR00T's t reaches -0.001 when u > s).
    g1 = torch._standard_gamma(torch.full((batch,), cfg.beta_alpha, device=device), generator=generator)
    g2 = torch._standard_gamma(torch.full((batch,), cfg.beta_beta, device=device), generator=generator)
    t = (cfg.beta_s - g1 / (g1 + g2)) / cfg.beta_s
    return (1.0 - t).clamp(max=1.0)


def build_head(cfg: HeadConfig, context_dim: int) -> nn.Module:
    """The head `model.head.kind` names; both take and return the paper's convention (tau = 1 is noise)."""
    if cfg.kind == "gr00t_n15":
        from harness.models.gr00t_head import Gr00tN15Head

        return Gr00tN15Head(cfg, context_dim)
    return FlowActionHead(cfg, context_dim)


def flow_interpolant(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """a^tau = tau * eps + (1 - tau) * a."""
    t = tau.view(-1, *([1] * (actions.dim() - 1)))
    return t * noise + (1 - t) * actions
