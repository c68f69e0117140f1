"""The V-JEPA 2-AC action-conditioned predictor, in the released checkpoint's state-dict layout.

V-JEPA 2-AC post-trains a predictor on top of the frozen V-JEPA 2 encoder: every context step is the
encoder's tokens of one frame, preceded by two conditioning tokens (the action, then the robot state,
each a Linear of the 7-D vector); the blocks attend block-causally over steps (a step sees itself and
the past) with 3-D rotary positions; a final LayerNorm and a Linear map back to the encoder width.
Published size: width 1024, 24 blocks, 16 heads, MLP ratio 4 (GELU), LayerNorm eps 1e-6, 256 px frames
of 16 px patches. The module names below are the checkpoint's keys (`predictor_embed`,
`action_encoder`, `state_encoder`, `extrinsics_encoder`, `predictor_blocks.N.{norm1, attn.qkv,
attn.proj, norm2, mlp.fc1, mlp.fc2}`, `predictor_norm`, `predictor_proj`), so the released
`predictor` state dict loads strictly, after the `module.` prefix of its DDP training is dropped.
Everything but the head count is read from the tensors' shapes; the head count (16) and the frame
grid it was trained on (256 / 16) are the published values unless `ac_predictor.json` beside the
checkpoint says otherwise.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from harness.errors import ThawError

SIDE_CONFIG = "ac_predictor.json"  # optional: num_heads / img_size / patch_size when not the published ones
COND_TOKENS = 2  # action, state (the extrinsics token is off in the released model)


@dataclass(frozen=True)
class ACPredictorConfig:
    embed_dim: int  # the encoder width the predictor reads and writes (ViT-g: 1408)
    width: int  # predictor width: D_t (1024 published)
    depth: int
    mlp_hidden: int
    action_dim: int  # 7: end-effector position, orientation, gripper
    num_heads: int = 16
    # the robot state's width: the published checkpoint's is its action width (7); one post-trained
    # on a target dataset reads that dataset's state (LIBERO: 8), so it is read from the checkpoint
    state_dim: int | None = None
    img_size: int = 256
    patch_size: int = 16
    ln_eps: float = 1e-6

    @property
    def grid(self) -> int:
        return self.img_size // self.patch_size


def rotate(x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Rotary embedding on the last dim of x [..., N, D] (D even) at positions pos [N]: consecutive
    pairs rotate by pos * 10000^(-2i/D), so q.k depends on positions only through their difference."""
    d = x.shape[-1]
    omega = 1.0 / 10000 ** (torch.arange(d // 2, dtype=x.dtype, device=x.device) / (d / 2))
    angle = (pos.to(x.dtype)[:, None] * omega).repeat_interleave(2, dim=-1)
    pairs = x.unflatten(-1, (-1, 2))
    turned = torch.stack((-pairs[..., 1], pairs[..., 0]), dim=-1).flatten(-2)
    return x * angle.cos() + turned * angle.sin()


class ACAttention(nn.Module):
    """Self-attention with the head dim split in three equal even slices rotated by the token's
    (step, row, column); conditioning tokens rotate only by their step, the rest of a head is unrotated."""

    def __init__(self, dim: int, num_heads: int, grid: int):
        super().__init__()
        if dim % num_heads:
            raise ThawError(f"V-JEPA 2-AC predictor width {dim} is not divisible by its {num_heads} heads "
                            f"(set num_heads in {SIDE_CONFIG})")
        self.num_heads, self.grid = num_heads, grid
        self.head_dim = dim // num_heads
        self.axis_dim = 2 * ((self.head_dim // 3) // 2)
        if self.axis_dim == 0:
            raise ThawError(f"V-JEPA 2-AC heads of {self.head_dim} dims are too narrow for 3-D rotary positions "
                            f"(need at least 6)")
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def _rotate_frames(self, t: torch.Tensor, steps: int, h: int, w: int) -> torch.Tensor:
        ids = torch.arange(steps * h * w, device=t.device)
        step, row, col = ids // (h * w), (ids % (h * w)) // w, ids % w
        # positions snap to the grid the model was trained on, so another frame size keeps the same span
        positions = (step.float(), row.float() * self.grid / h, col.float() * self.grid / w)
        a, parts = self.axis_dim, []
        for i, pos in enumerate(positions):
            parts.append(rotate(t[..., i * a:(i + 1) * a], pos))
        return torch.cat([*parts, t[..., 3 * a:]], dim=-1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, steps: int, h: int, w: int) -> torch.Tensor:
        B, N, C = x.shape
        q, k, v = self.qkv(x).unflatten(-1, (3, self.num_heads, self.head_dim)).permute(2, 0, 3, 1, 4)
        per_step = COND_TOKENS + h * w

        def place(t: torch.Tensor) -> torch.Tensor:  # [B, heads, N, hd] with positions applied
            t = t.unflatten(2, (steps, per_step))
            cond, frames = t[:, :, :, :COND_TOKENS], t[:, :, :, COND_TOKENS:].flatten(2, 3)
            step_ids = torch.arange(steps, device=t.device).repeat_interleave(COND_TOKENS)
            a = self.axis_dim
            cond = cond.flatten(2, 3)
            cond = torch.cat([rotate(cond[..., :a], step_ids), cond[..., a:]], dim=-1)
            frames = self._rotate_frames(frames, steps, h, w)
            return torch.cat([cond.unflatten(2, (steps, COND_TOKENS)), frames.unflatten(2, (steps, h * w))],
                             dim=3).flatten(2, 3)

        out = F.scaled_dot_product_attention(place(q), place(k), v, attn_mask=mask)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class ACMLP(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class ACBlock(nn.Module):
    def __init__(self, cfg: ACPredictorConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.width, eps=cfg.ln_eps)
        self.attn = ACAttention(cfg.width, cfg.num_heads, cfg.grid)
        self.norm2 = nn.LayerNorm(cfg.width, eps=cfg.ln_eps)
        self.mlp = ACMLP(cfg.width, cfg.mlp_hidden)

    def forward(self, x, mask, steps, h, w):
        x = x + self.attn(self.norm1(x), mask, steps, h, w)
        return x + self.mlp(self.norm2(x))


def block_causal_mask(steps: int, tokens_per_step: int, device=None) -> torch.Tensor:
    """bool [N, N], True = may attend: every token of step i sees all tokens of steps <= i."""
    step = torch.arange(steps * tokens_per_step, device=device) // tokens_per_step
    return step[:, None] >= step[None, :]


class ACPredictor(nn.Module):
    def __init__(self, cfg: ACPredictorConfig):
        super().__init__()
        self.cfg = cfg
        self.predictor_embed = nn.Linear(cfg.embed_dim, cfg.width)
        self.action_encoder = nn.Linear(cfg.action_dim, cfg.width)
        self.state_encoder = nn.Linear(cfg.state_dim or cfg.action_dim, cfg.width)
        # in the released layout though unused there (use_extrinsics=False): kept so the load is strict
        self.extrinsics_encoder = nn.Linear(cfg.action_dim - 1, cfg.width)
        self.predictor_blocks = nn.ModuleList(ACBlock(cfg) for _ in range(cfg.depth))
        self.predictor_norm = nn.LayerNorm(cfg.width, eps=cfg.ln_eps)
        self.predictor_proj = nn.Linear(cfg.width, cfg.embed_dim)

    def hidden(self, tokens: torch.Tensor, actions: torch.Tensor, states: torch.Tensor, h: int, w: int,
               layer: int | str = "predictor_norm") -> torch.Tensor:
        """tokens [B, T*h*w, embed_dim] (T steps of an h x w grid), actions/states [B, T, action_dim] ->
        the frame tokens' hidden state [B, T*h*w, width] after block `layer` (1..depth) or after
        `predictor_norm` (the input of `predictor_proj`)."""
        B, n, _ = tokens.shape
        steps = n // (h * w)
        x = self.predictor_embed(tokens).view(B, steps, h * w, -1)
        cond = torch.stack([self.action_encoder(actions), self.state_encoder(states)], dim=2)
        x = torch.cat([cond, x], dim=2).flatten(1, 2)
        mask = block_causal_mask(steps, COND_TOKENS + h * w, x.device)
        last = self.cfg.depth if layer == "predictor_norm" else int(layer)
        for block in self.predictor_blocks[:last]:
            x = block(x, mask, steps, h, w)
        x = x.view(B, steps, COND_TOKENS + h * w, -1)[:, :, COND_TOKENS:].flatten(1, 2)
        return self.predictor_norm(x) if layer == "predictor_norm" else x

    def forward(self, tokens, actions, states, h: int, w: int) -> torch.Tensor:
        """The predicted next-step encoder tokens [B, T*h*w, embed_dim]."""
        return self.predictor_proj(self.hidden(tokens, actions, states, h, w))


def _released_state_dict(path: Path) -> dict[str, torch.Tensor]:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:  # a damaged or foreign file: say which, keep the cause
        raise ThawError(f"'{path}' is not a readable V-JEPA 2-AC checkpoint ({type(exc).__name__}: {exc})") from exc
    state = ckpt.get("predictor") if isinstance(ckpt, dict) else None
    if not isinstance(state, dict):
        raise ThawError(f"'{path}' has no 'predictor' state dict (the released V-JEPA 2-AC checkpoint has one)")
    return {k.removeprefix("module."): v for k, v in state.items()}


def checkpoint_file(folder: str | Path) -> Path:
    """The one *.pt in a V-JEPA 2-AC weights folder (the released file is vjepa2-ac-vitg.pt)."""
    found = sorted(Path(folder).expanduser().glob("*.pt"))
    if len(found) != 1:
        what = "no *.pt file" if not found else f"{len(found)} *.pt files ({', '.join(p.name for p in found)})"
        raise ThawError(f"'{folder}' has {what}; a V-JEPA 2-AC folder holds one checkpoint with a 'predictor' "
                        "state dict (the released vjepa2-ac-vitg.pt) beside the encoder's config.json")
    return found[0]


def predictor_depth(folder: str | Path) -> int | None:
    """The predictor's block count from its checkpoint's keys (memory-mapped: no tensor is read), or
    None where the folder holds no readable checkpoint (the loader then says what is wrong)."""
    try:
        state = _released_state_dict(checkpoint_file(folder))
    except ThawError:
        return None
    return len({k.split(".")[1] for k in state if k.startswith("predictor_blocks.")}) or None


def read_config(folder: str | Path, state: dict[str, torch.Tensor] | None = None) -> ACPredictorConfig:
    folder = Path(folder).expanduser()
    state = _released_state_dict(checkpoint_file(folder)) if state is None else state
    try:
        width, embed_dim = state["predictor_embed.weight"].shape
        action_dim = state["action_encoder.weight"].shape[1]
        state_dim = state["state_encoder.weight"].shape[1]
        mlp_hidden = state["predictor_blocks.0.mlp.fc1.weight"].shape[0]
    except KeyError as exc:
        raise ThawError(f"'{folder}': the predictor state dict lacks {exc.args[0]}; not the V-JEPA 2-AC layout") from None
    depth = len({k.split(".")[1] for k in state if k.startswith("predictor_blocks.")})
    side = folder / SIDE_CONFIG
    extra = json.loads(side.read_text()) if side.is_file() else {}
    unknown = set(extra) - {"num_heads", "img_size", "patch_size"}
    if unknown:
        raise ThawError(f"{side}: unknown keys {sorted(unknown)} (valid: num_heads, img_size, patch_size)")
    return ACPredictorConfig(embed_dim=int(embed_dim), width=int(width), depth=depth, mlp_hidden=int(mlp_hidden),
                             action_dim=int(action_dim), state_dim=int(state_dim),
                             **{k: int(v) for k, v in extra.items()})


def load_predictor(folder: str | Path) -> ACPredictor:
    path = checkpoint_file(folder)
    state = _released_state_dict(path)
    model = ACPredictor(read_config(folder, state))
    try:
        result = model.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # shapes off the layout (e.g. a state width other than the action width)
        first = str(exc).splitlines()[1].strip() if "\n" in str(exc) else str(exc)
        raise ThawError(f"'{path}' does not match the V-JEPA 2-AC predictor layout: {first}") from None
    if result.missing_keys or result.unexpected_keys:
        raise ThawError(f"'{path}' does not match the V-JEPA 2-AC predictor layout: missing "
                        f"{result.missing_keys[:3]}, unexpected {result.unexpected_keys[:3]}")
    return model.eval()


def save_released(model: ACPredictor, folder: str | Path, name: str = "vjepa2-ac.pt") -> Path:
    """Write `model` as the released checkpoint stores it: {'predictor': DDP-prefixed state dict}, plus the
    side config when it is not the published head count / frame grid."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    torch.save({"predictor": {f"module.{k}": v for k, v in model.state_dict().items()}}, folder / name)
    cfg = asdict(model.cfg)
    published = ACPredictorConfig(1, 1, 1, 1, 1)
    extra = {k: cfg[k] for k in ("num_heads", "img_size", "patch_size") if cfg[k] != getattr(published, k)}
    if extra:
        (folder / SIDE_CONFIG).write_text(json.dumps(extra))
    return folder / name
