"""GR00T N1.5's flow-matching action head, as StarVLA's QwenGR00T builds it (`model.head.kind: gr00t_n15`).

Its module tree, and so its state-dict keys, are those StarVLA saves under `action_model.`, which
is what lets `thaw import starvla` move a released checkpoint's head over one tensor to one tensor:

    model.timestep_encoder.timestep_embedder.linear_{1,2}   flow time -> conditioning vector temb [D]
    model.transformer_blocks.<i>.norm1.linear               AdaLayerNorm: (scale, shift) from temb
    model.transformer_blocks.<i>.attn1.to_{q,k,v}, to_out.0 cross-attention to the backbone states
                                                            (odd blocks self-attend when interleaved)
    model.transformer_blocks.<i>.ff.net.{0.proj,2}          tanh-GELU feed-forward
    model.transformer_blocks.<i>.pos_embed.pe               (block_positions: sinusoidal only)
    model.proj_out_{1,2}                                    final (shift, scale) from temb, output proj
    state_encoder.layer{1,2}                                ReLU MLP: state -> one token
    action_encoder.layer{1,2,3}                             noisy actions (+ sinusoid of the time) -> tokens
    action_decoder.layer{1,2}                               ReLU MLP: DiT output -> velocity
    future_tokens.weight, position_embedding.weight         learned tokens; action-token positions

The DiT reads the backbone's hidden states directly (cross-attention keys are context_dim wide).
Isaac-GR00T's own N1.5 head also normalises them (a `vlln` LayerNorm and a `vl_self_attention`
stack) and uses per-embodiment (category-specific) encoder/decoder MLPs; StarVLA's QwenGR00T keeps
neither, and this class follows StarVLA, since its checkpoints are the ones imported.

Conventions. GR00T's flow time t runs the other way from the paper's: t = 1 is data, t = 0 noise,
x_t = (1 - t) eps + t a, and the head predicts a - eps. The paper's tau is 1 - t, so x_t is the
paper's a^tau, and GR00T's prediction is minus the paper's velocity eps - a. The network also
never sees t itself: it sees floor(t * timestep_buckets), an integer in [0, buckets). Sampling
starts at t = 0 (noise) and takes Euler steps x += (1/N) * prediction at t_i = i / N, each
discretised the same way. This class keeps all of that inside:

- `forward(noisy, tau, ...)` takes the paper's tau, runs GR00T's network at t = 1 - tau
  (discretised), and returns the paper's velocity (minus GR00T's prediction), so the policy's
  loss ||v - (eps - a)||^2 is GR00T's own ||pred - (a - eps)||^2, term for term;
- `integrate` is GR00T's own sampler (its time grid and its discretisation), started from the
  same noise, so an imported checkpoint samples as it did where it was trained.
Training times come from `sample_tau`; `time_sampling: beta` is GR00T's Beta(1.5, 1) on t.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from harness.config_schema import HeadConfig

TIME_CHANNELS = 256  # width of the timestep encoder's sinusoid (GR00T's fixed choice)
BLOCK_NORM_EPS = 1e-5
OUT_NORM_EPS = 1e-6


def timestep_sinusoid(t: torch.Tensor, channels: int = TIME_CHANNELS) -> torch.Tensor:
    """The timestep encoder's input: [cos, sin] of t * 10000^(-k / (half - 1)), k < half.

    The frequency exponent divides by half - 1 (diffusers' `downscale_freq_shift=1`) and the cosine
    half comes first (`flip_sin_to_cos=True`), as in the encoder GR00T was trained with."""
    half = channels // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / (half - 1))
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.cos(), angles.sin()], dim=-1)


def action_time_sinusoid(t: torch.Tensor, width: int) -> torch.Tensor:
    """The action encoder's time features [..., width]: [sin, cos] of t * 10000^(-k / half)."""
    half = width // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    angles = t.float()[..., None] * freqs
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def block_sinusoid_table(rows: int, width: int) -> torch.Tensor:
    """[1, rows, width]: sin at even channels, cos at odd, of position * 10000^(-2k / width)."""
    position = torch.arange(rows, dtype=torch.float32)[:, None]
    freqs = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10000.0) / width))
    table = torch.zeros(1, rows, width)
    table[0, :, 0::2] = torch.sin(position * freqs)
    table[0, :, 1::2] = torch.cos(position * freqs)
    return table


class _Embedder(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.linear_1 = nn.Linear(TIME_CHANNELS, width)
        self.linear_2 = nn.Linear(width, width)

    def forward(self, x):
        return self.linear_2(F.silu(self.linear_1(x)))


class _TimestepEncoder(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.timestep_embedder = _Embedder(width)

    def forward(self, t_discrete: torch.Tensor) -> torch.Tensor:
        return self.timestep_embedder(timestep_sinusoid(t_discrete))


class _AdaNorm(nn.Module):
    """LayerNorm without affine, then x * (1 + scale) + shift from temb (scale is the first half)."""

    def __init__(self, width: int):
        super().__init__()
        self.linear = nn.Linear(width, 2 * width)

    def forward(self, x, temb):
        scale, shift = self.linear(F.silu(temb)).chunk(2, dim=-1)
        return F.layer_norm(x, x.shape[-1:], eps=BLOCK_NORM_EPS) * (1 + scale[:, None]) + shift[:, None]


class _Attention(nn.Module):
    def __init__(self, width: int, heads: int, kv_width: int, bias: bool, dropout: float):
        super().__init__()
        self.heads = heads
        self.to_q = nn.Linear(width, width, bias=bias)
        self.to_k = nn.Linear(kv_width, width, bias=bias)
        self.to_v = nn.Linear(kv_width, width, bias=bias)
        self.to_out = nn.ModuleList([nn.Linear(width, width), nn.Dropout(dropout)])

    def forward(self, x, kv, attend: torch.Tensor | None):
        """attend: bool [B, 1, 1, L], True where a key may be attended (None: every key)."""
        B, T, D = x.shape

        def split(t):
            return t.view(B, -1, self.heads, D // self.heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(split(self.to_q(x)), split(self.to_k(kv)), split(self.to_v(kv)),
                                             attn_mask=attend)
        return self.to_out[1](self.to_out[0](out.transpose(1, 2).reshape(B, T, D)))


class _GeluProj(nn.Module):
    def __init__(self, width: int, inner: int):
        super().__init__()
        self.proj = nn.Linear(width, inner)

    def forward(self, x):
        return F.gelu(self.proj(x), approximate="tanh")


class _FeedForward(nn.Module):
    def __init__(self, width: int, inner: int, dropout: float, final_dropout: bool):
        super().__init__()
        # indices are part of the key layout: net.0 (projection + GELU), net.2 (output projection)
        layers = [_GeluProj(width, inner), nn.Dropout(dropout), nn.Linear(inner, width)]
        self.net = nn.ModuleList(layers + ([nn.Dropout(dropout)] if final_dropout else []))

    def forward(self, x):
        for layer in self.net:
            x = layer(x)
        return x


class _Block(nn.Module):
    def __init__(self, cfg: HeadConfig, kv_width: int | None):
        super().__init__()
        g, d = cfg.gr00t, cfg.hidden
        self.cross = kv_width is not None
        self.norm1 = _AdaNorm(d)
        self.attn1 = _Attention(d, cfg.heads, kv_width or d, g.attention_bias, g.dropout)
        self.ff = _FeedForward(d, cfg.mlp_ratio * d, g.dropout, g.final_dropout)
        self.drop_attn = g.dropout if g.final_dropout else 0.0
        if g.block_positions == "sinusoidal":
            self.pos_embed = _BlockPositions(g.max_block_positions, d)

    def forward(self, x, temb, context, attend):
        h = self.norm1(x, temb)
        if hasattr(self, "pos_embed"):
            h = self.pos_embed(h)
        a = self.attn1(h, context, attend) if self.cross else self.attn1(h, h, None)
        x = x + F.dropout(a, self.drop_attn, self.training)
        return x + self.ff(F.layer_norm(x, x.shape[-1:], eps=BLOCK_NORM_EPS))


class _BlockPositions(nn.Module):
    def __init__(self, rows: int, width: int):
        super().__init__()
        self.register_buffer("pe", block_sinusoid_table(rows, width))  # saved: it is in the checkpoint

    def forward(self, x):
        return x + self.pe[:, :x.shape[1]]


class _DiT(nn.Module):
    def __init__(self, cfg: HeadConfig, context_dim: int):
        super().__init__()
        d = cfg.hidden
        self.timestep_encoder = _TimestepEncoder(d)
        interleave = cfg.gr00t.interleave_self_attention
        self.transformer_blocks = nn.ModuleList(
            _Block(cfg, None if (interleave and i % 2 == 1) else context_dim) for i in range(cfg.layers))
        self.proj_out_1 = nn.Linear(d, 2 * d)
        self.proj_out_2 = nn.Linear(d, cfg.gr00t.output_dim)

    def forward(self, tokens, t_discrete, context, attend):
        temb = self.timestep_encoder(t_discrete)
        x = tokens
        for block in self.transformer_blocks:
            x = block(x, temb, context, attend)
        shift, scale = self.proj_out_1(F.silu(temb)).chunk(2, dim=-1)  # here shift is the first half
        x = F.layer_norm(x, x.shape[-1:], eps=OUT_NORM_EPS) * (1 + scale[:, None]) + shift[:, None]
        return self.proj_out_2(x)


class _MLP(nn.Module):
    def __init__(self, n_in: int, hidden: int, n_out: int):
        super().__init__()
        self.layer1 = nn.Linear(n_in, hidden)
        self.layer2 = nn.Linear(hidden, n_out)

    def forward(self, x):
        return self.layer2(F.relu(self.layer1(x)))


class _ActionEncoder(nn.Module):
    def __init__(self, action_dim: int, width: int):
        super().__init__()
        self.layer1 = nn.Linear(action_dim, width)
        self.layer2 = nn.Linear(2 * width, width)
        self.layer3 = nn.Linear(width, width)

    def forward(self, actions, t_discrete):
        B, K, _ = actions.shape
        time = action_time_sinusoid(t_discrete[:, None].expand(B, K), self.layer3.out_features)
        x = torch.cat([self.layer1(actions), time.to(actions.dtype)], dim=-1)
        return self.layer3(F.silu(self.layer2(x)))


class Gr00tN15Head(nn.Module):
    block_type = _Block  # what FSDP shards one by one (harness.train.fsdp)

    def __init__(self, cfg: HeadConfig, context_dim: int):
        super().__init__()
        self.cfg = cfg
        g, d = cfg.gr00t, cfg.hidden
        self.model = _DiT(cfg, context_dim)
        if g.use_state:
            self.state_encoder = _MLP(cfg.state_dim, g.mlp_hidden, d)
        self.action_encoder = _ActionEncoder(cfg.action_dim, d)
        self.action_decoder = _MLP(g.output_dim, g.mlp_hidden, cfg.action_dim)
        self.future_tokens = nn.Embedding(g.future_tokens, d)
        nn.init.normal_(self.future_tokens.weight, std=0.02)
        if g.add_pos_embed:
            self.position_embedding = nn.Embedding(g.max_seq_len, d)
            nn.init.normal_(self.position_embedding.weight, std=0.02)

    def encode_context(self, hidden: torch.Tensor) -> torch.Tensor:
        """The backbone's hidden states as they are: StarVLA's head has no context projection."""
        return hidden.float()

    def discretize(self, t: torch.Tensor) -> torch.Tensor:
        """GR00T's data-time t in [0, 1] -> its integer timestep floor(t * buckets)."""
        return (t * self.cfg.gr00t.timestep_buckets).long()

    def predict(self, noisy: torch.Tensor, t_discrete: torch.Tensor, state: torch.Tensor, context: torch.Tensor,
                context_mask: torch.Tensor) -> torch.Tensor:
        """GR00T's own output for x_t [B, K, A] at integer timesteps [B]: its estimate of a - eps."""
        B, K, _ = noisy.shape
        tokens = self.action_encoder(noisy.float(), t_discrete)
        if self.cfg.gr00t.add_pos_embed:
            tokens = tokens + self.position_embedding.weight[:K][None]
        parts = [self.future_tokens.weight[None].expand(B, -1, -1), tokens]
        if self.cfg.gr00t.use_state:
            parts.insert(0, self.state_encoder(state.float())[:, None])
        attend = (context_mask != 0)[:, None, None, :]
        out = self.model(torch.cat(parts, dim=1), t_discrete, context, attend)
        return self.action_decoder(out)[:, -K:]

    def forward(self, noisy_actions, tau, state, context, context_mask) -> torch.Tensor:
        """The paper's velocity eps - a at the paper's flow time tau [B] (tau = 1 is noise)."""
        t = self.discretize(1.0 - tau.float())
        return -self.predict(noisy_actions, t, state, context, context_mask)

    def integrate(self, x, state, context, context_mask, steps: int) -> torch.Tensor:
        """GR00T's sampler: from noise x [B, K, A] at t = 0, `steps` Euler steps x += dt * pred at
        t_i = i / steps (discretised), -> actions [B, K, A]."""
        dt = 1.0 / steps
        B = x.shape[0]
        for i in range(steps):
            t = torch.full((B,), int(i / float(steps) * self.cfg.gr00t.timestep_buckets), dtype=torch.long,
                           device=x.device)
            x = x + dt * self.predict(x, t, state, context, context_mask)
        return x
