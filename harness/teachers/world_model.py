"""A small action-conditioned world model the harness trains itself, and its control twin.

`FrameModel`: a conv encoder maps each view's current frame to a latent f (the teacher
feature, D_t = `dim`); a decoder maps (f, embedded actions a[t : t+S], view embedding) to a
low-resolution frame.
  - world model (horizon k > 0): the decoder predicts frame t+k as a change of the current
    frame: a flow field that moves the current frame's pixels (`warp`; an arm that moves, a
    wrist camera that moves with the hand, shift what they see rather than repaint it) plus a
    residual. The decoder sees the scene only through the latent (no skip connection from the
    encoder): the current frame reaches the output only as the canvas the flow moves, so the
    part of the prediction that depends on the scene (where the arm is, which pixels move) is
    carried by the latent; a flow the actions alone fix (the wrist camera's own motion) needs
    none of it (docs/miniature.md measures both);
  - control (horizon 0): the same architecture, parameter for parameter, reconstructs the
    current frame from the latent (an autoencoder). No future target is ever seen. (With the
    residual path a present-frame target would be trivially zero, so the control has none.)
A sweep comparing the two asks whether a gain comes from the future-prediction objective or
from any frozen representation of the frames.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from harness import integrity
from harness.errors import ThawError
from harness.io import load_safetensors, read_json_file
from harness.teachers.base import Teacher, TeacherInfo, as_tensor, weights_digest

CONFIG_FILE, WEIGHTS_FILE = "teacher.json", "model.safetensors"


@dataclass(frozen=True)
class WorldModelConfig:
    views: tuple[str, ...] = ("agentview", "wrist")
    image_size: int = 64
    channels: tuple[int, ...] = (16, 32, 64, 64)  # one stride-2 conv each: 64 px -> a 4x4 grid
    latent_channels: int = 4  # D_t = latent_channels * grid**2 (64 for the defaults)
    action_dim: int = 7
    action_steps: int = 4  # S: actions fed to the decoder (same for world model and control)
    horizon: int = 4  # k frames ahead; 0 = control teacher (reconstruct the present)
    target_size: int = 32
    decoder_channels: int = 64  # width of the decoder's first (grid-resolution) layer
    # the world model moves the present frame's pixels along a flow field it predicts from the latent and
    # the actions, then adds a residual; without it, it only adds a residual (teachers saved before it)
    warp: bool = True

    @property
    def kind(self) -> str:
        return "control" if self.horizon == 0 else "world"

    @property
    def grid(self) -> int:
        return self.image_size // 2 ** len(self.channels)

    @property
    def dim(self) -> int:
        return self.latent_channels * self.grid**2


class FrameModel(nn.Module):
    """The latent is a small spatial map (latent_channels x grid x grid), flattened into the
    feature: a spatial bottleneck keeps where things are, which is what dynamics move."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.grid < 1 or cfg.target_size % cfg.grid or cfg.target_size < cfg.grid:
            raise ThawError(f"image_size {cfg.image_size} / {len(cfg.channels)} stride-2 convs gives grid {cfg.grid}; "
                            f"target_size {cfg.target_size} must be a multiple of it")
        layers, c_in = [], 3
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, 4, stride=2, padding=1), nn.GELU()]
            c_in = c
        self.encoder = nn.Sequential(*layers, nn.Conv2d(c_in, cfg.latent_channels, 1))
        cond = 16
        self.action_embed = nn.Linear(cfg.action_steps * cfg.action_dim, cond)
        self.view_embed = nn.Embedding(len(cfg.views), cond)
        c = cfg.decoder_channels
        dec = [nn.Conv2d(cfg.latent_channels + cond, c, 3, padding=1), nn.GELU()]
        for _ in range(int(np.log2(cfg.target_size // cfg.grid))):
            dec += [nn.ConvTranspose2d(c, max(c // 2, 16), 4, 2, 1), nn.GELU()]
            c = max(c // 2, 16)
        # 3 residual channels, then 2 flow channels (x, y) where the model warps; the control, the same
        # modules parameter for parameter, reads the first 3 as its reconstruction
        self.decoder = nn.Sequential(*dec, nn.Conv2d(c, 3 + 2 * cfg.warp, 3, padding=1))
        # zero output at init: the world model starts exactly at "copy the present" and can only
        # improve on it by learning what the actions do
        nn.init.zeros_(self.decoder[-1].weight)
        nn.init.zeros_(self.decoder[-1].bias)

    @staticmethod
    def to_unit(frames: torch.Tensor) -> torch.Tensor:
        """uint8 [..., H, W, 3] -> float [..., 3, H, W] in [0, 1]."""
        return frames.float().div(255.0).movedim(-1, -3)

    def latent_map(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 [B, V, H, W, 3] -> [B*V, latent_channels, grid, grid]."""
        return self.encoder(self.to_unit(frames).flatten(0, 1) * 2 - 1)

    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 [B, V, H, W, 3] -> the teacher feature [B, V, dim]."""
        B, V = frames.shape[:2]
        return self.latent_map(frames).reshape(B, V, -1)

    def small(self, frames: torch.Tensor) -> torch.Tensor:
        """The decoder's target space: [B, V, 3, s, s] in [0, 1]."""
        B, V = frames.shape[:2]
        x = self.to_unit(frames).flatten(0, 1)
        s = self.cfg.target_size
        return F.interpolate(x, size=(s, s), mode="area").view(B, V, 3, s, s)

    def forward(self, frames: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Predicted target frame [B, V, 3, s, s]: frame t+k (world) or frame t (control)."""
        B, V = frames.shape[:2]
        z = self.latent_map(frames)
        g = self.cfg.grid
        cond = self.action_embed(actions.flatten(1).float()).unsqueeze(1) + self.view_embed.weight.unsqueeze(0)
        cond = cond.flatten(0, 1)[:, :, None, None].expand(-1, -1, g, g)
        s = self.cfg.target_size
        out = self.decoder(torch.cat([z, cond], dim=1))
        residual = out[:, :3].reshape(B, V, 3, s, s)
        if self.cfg.horizon == 0:
            return residual
        now = self.small(frames)
        if self.cfg.warp:
            now = self.warped(now, out[:, 3:5]).view(B, V, 3, s, s)
        return now + residual  # the change, computed from the latent and the actions alone

    @staticmethod
    def warped(now: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
        """Each output pixel read from the present frame [B, V, 3, s, s] at its position plus `flow`
        [B*V, 2, s, s] (in units of the frame's half-width): how a moving arm or a moving wrist camera
        carries what it sees. Zero flow is the identity."""
        n, _, s, _ = flow.shape
        axis = (torch.arange(s, dtype=flow.dtype) * 2 + 1) / s - 1  # pixel centres in [-1, 1]
        base = torch.stack(torch.meshgrid(axis, axis, indexing="xy"), dim=-1)  # [s, s, (x, y)]
        grid = base.unsqueeze(0) + flow.movedim(1, -1)
        return F.grid_sample(now.flatten(0, 1), grid, mode="bilinear", padding_mode="border", align_corners=False)


@dataclass
class Transitions:
    """Training tuples in memory: frames [N, V, H, W, 3] uint8, targets (frame t+k) alike,
    actions [N, S, A] float, episode [N] (held-out split is by episode)."""

    frames: np.ndarray
    future: np.ndarray
    actions: np.ndarray
    episode: np.ndarray


def transitions_from_dataset(ds, horizon: int, action_steps: int, stride: int = 1) -> Transitions:
    """From a `harness.data.dataset.FrameDataset`: every `stride`-th frame, its frame t+k (clamped to the
    episode end) and the actions a[t : t+S] (padded with the last action)."""
    frames, future, actions, episode = [], [], [], []
    src = ds.source
    for e, ep in enumerate(src.episodes):
        views = [np.stack([ds._image(f) for f in src.frames(e, k)]) for k in ds.camera_keys]  # V x [T, H, W, 3]
        clip = np.stack(views, axis=1)  # [T, V, H, W, 3]
        T = len(clip)
        act = ds.action_normalizer.normalize(ep.action).astype(np.float32)
        for t in range(0, T, stride):
            frames.append(clip[t])
            future.append(clip[min(t + horizon, T - 1)])
            actions.append(act[np.minimum(np.arange(t, t + action_steps), T - 1)])
            episode.append(ep.index)
    if not frames:
        raise ThawError("the dataset has no frames to train a world model on")
    return Transitions(np.stack(frames), np.stack(future), np.stack(actions), np.asarray(episode))


def split_episodes(episode: np.ndarray, holdout: float) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) frame indices, whole episodes held out, spread evenly over the episode ids: a
    corpus is written task by task, so the last ids alone would hold out one task only."""
    ids = np.unique(episode)
    n_hold = max(1, int(round(len(ids) * holdout))) if len(ids) > 1 else 0
    picks = np.floor((np.arange(n_hold) + 0.5) * len(ids) / max(n_hold, 1)).astype(int)
    held = set(ids[picks].tolist()) if n_hold else set()
    mask = np.array([e in held for e in episode])
    return np.flatnonzero(~mask), np.flatnonzero(mask)


def _loss(model: FrameModel, tr: Transitions, idx: np.ndarray) -> torch.Tensor:
    frames = torch.from_numpy(tr.frames[idx])
    target_frames = frames if model.cfg.horizon == 0 else torch.from_numpy(tr.future[idx])
    pred = model(frames, torch.from_numpy(tr.actions[idx]))
    return F.mse_loss(pred, model.small(target_frames))


@torch.no_grad()
def evaluate(model: FrameModel, tr: Transitions, idx: np.ndarray, batch: int = 256) -> dict[str, float]:
    """Held-out MSE (pixels in [0, 1] at target_size) of the model's target, and of copying the present
    frame as the prediction of frame t+k; both also per view (a wrist camera moves with the hand, so its
    whole image changes, where a fixed camera sees only the arm and the objects move)."""
    model.eval()
    tot, n = 0.0, 0
    copy, future_pred = torch.zeros(len(model.cfg.views)), torch.zeros(len(model.cfg.views))
    for i in range(0, len(idx), batch):
        sel = idx[i:i + batch]
        frames, fut = torch.from_numpy(tr.frames[sel]), torch.from_numpy(tr.future[sel])
        pred = model(frames, torch.from_numpy(tr.actions[sel]))
        now, later = model.small(frames), model.small(fut)
        target = now if model.cfg.horizon == 0 else later
        w = len(sel)
        tot += F.mse_loss(pred, target).item() * w
        copy += (now - later).pow(2).mean((2, 3, 4)).sum(0)
        future_pred += (pred - later).pow(2).mean((2, 3, 4)).sum(0)
        n += w
    model.train()
    per_view = {v: {"future_mse": future_pred[i].item() / n, "copy_present": copy[i].item() / n}
                for i, v in enumerate(model.cfg.views)}
    return {"heldout_loss": tot / n, "heldout_copy_present": copy.mean().item() / n,
            "heldout_future_mse": future_pred.mean().item() / n, "heldout_views": per_view}


def train_world_model(tr: Transitions, cfg: WorldModelConfig, steps: int = 500, batch_size: int = 32,
                      lr: float = 2e-3, seed: int = 0, holdout: float = 0.2, progress: bool = False) -> tuple[FrameModel, dict]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = FrameModel(cfg)
    train_idx, held_idx = split_episodes(tr.episode, holdout)
    if len(held_idx) == 0:
        held_idx = train_idx
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=lr * 0.1)
    from tqdm import tqdm

    bar = tqdm(range(steps), desc=f"train {cfg.kind} teacher", disable=not progress)
    loss = torch.zeros(())
    for _ in bar:
        loss = _loss(model, tr, rng.choice(train_idx, size=min(batch_size, len(train_idx)), replace=False))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        bar.set_postfix(loss=f"{loss.item():.4f}")
    metrics = {"kind": cfg.kind, "steps": steps, "train_loss_last": loss.item(), "train_frames": int(len(train_idx)),
               "heldout_frames": int(len(held_idx)), **evaluate(model, tr, held_idx)}
    return model.eval(), metrics


def save_world_model(model: FrameModel, folder: str | Path, metrics: dict | None = None) -> Path:
    from safetensors.torch import save_file

    from harness.cache.format import atomic_write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{WEIGHTS_FILE}.tmp"
    save_file(model.state_dict(), str(tmp))
    tmp.replace(folder / WEIGHTS_FILE)
    atomic_write_json(folder / CONFIG_FILE, {"config": asdict(model.cfg), "kind": model.cfg.kind, "metrics": metrics or {}})
    integrity.record(folder, [folder / WEIGHTS_FILE, folder / CONFIG_FILE])
    return folder


def train_teacher(run_cfg, ds, out: str | Path, kind: str = "world", horizon: int = 4, action_steps: int = 4,
                  latent_channels: int = 4, steps: int = 1000, batch_size: int = 32, lr: float = 3e-3,
                  stride: int = 1, seed: int = 0, warp: bool = True, progress: bool = True
                  ) -> tuple[FrameModel, WorldModelConfig, dict]:
    """Train the harness world model (kind "world": predicts the frame `horizon` steps ahead) or its
    same-size control (kind "control": reconstructs the present) on a FrameDataset, and save it."""
    from harness.errors import ThawError

    horizon_used = 0 if kind == "control" else horizon
    if kind == "world" and horizon_used < 1:
        raise ThawError("--horizon must be >= 1 for a world model (the control teacher is --kind control)")
    wm = WorldModelConfig(views=tuple(run_cfg.model.views), image_size=run_cfg.model.image_size,
                          action_dim=int(ds.source.episodes[0].action.shape[1]), action_steps=action_steps,
                          horizon=horizon_used, latent_channels=latent_channels, warp=warp)
    # the control sees the same frames/actions; its `future` is simply never read
    longest = max((e.length for e in ds.source.episodes), default=0)
    if horizon_used >= longest:  # every target would be the clamped last frame: no future to learn
        raise ThawError(f"--horizon {horizon_used} is not shorter than the longest episode ({longest} frames); "
                        f"use a horizon below {longest}")
    tr = transitions_from_dataset(ds, max(horizon_used, horizon), action_steps, stride=stride)
    model, metrics = train_world_model(tr, wm, steps=steps, batch_size=batch_size, lr=lr, seed=seed,
                                       progress=progress)
    metrics["dataset"] = str(run_cfg.data.dataset)
    save_world_model(model, out, metrics)
    return model, wm, metrics


def load_world_model(folder: str | Path) -> FrameModel:
    folder = Path(folder).expanduser()
    if not (folder / CONFIG_FILE).is_file():
        raise ThawError(f"'{folder}' is not a harness world-model folder (no {CONFIG_FILE}; train one with `thaw teacher train`)")
    integrity.verify_tree(folder, "teacher file")
    raw = read_json_file(folder / CONFIG_FILE, "world-model config")["config"]
    raw.setdefault("warp", False)  # saved before the warp existed: residual only
    cfg = WorldModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})
    model = FrameModel(cfg)
    model.load_state_dict(load_safetensors(folder / WEIGHTS_FILE, "world-model weights"))
    return model.eval()


class WorldModelTeacher(Teacher):
    """The frozen encoder latent of a harness-trained `FrameModel`, per view."""

    def __init__(self, model: FrameModel, digest: str = ""):
        self.model = model.eval()
        name = "thaw-control" if model.cfg.kind == "control" else "thaw-wm"
        self.info = TeacherInfo(name=name, layer="latent", dim=model.cfg.dim, weights=digest)

    @classmethod
    def from_pretrained(cls, folder: str | Path) -> WorldModelTeacher:
        return cls(load_world_model(folder), weights_digest(folder))

    def _features(self, batch):
        images = as_tensor(batch["images"])
        if images.shape[1] != len(self.model.cfg.views):
            raise ThawError(f"teacher {self.info.name} was trained on {len(self.model.cfg.views)} views, got {images.shape[1]}")
        size = self.model.cfg.image_size
        if tuple(images.shape[2:4]) != (size, size):
            raise ThawError(f"teacher {self.info.name} was trained on {size}x{size} frames, got {tuple(images.shape[2:4])}")
        return self.model.encode(images)
