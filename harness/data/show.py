"""`thaw data show`: a PNG strip of one episode, one row per camera view, frames left to right."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from harness.data.lerobot_read import LeRobotDataset
from harness.errors import ThawError


def episode_strip(ds: LeRobotDataset, episode: int = 0, frames: int = 8, views: tuple[str, ...] = (),
                  camera_map: dict[str, str] | None = None, scale: int = 2) -> Image.Image:
    if not 0 <= episode < len(ds):
        raise ThawError(f"episode {episode} out of range; '{ds.root}' has {len(ds)} episodes (0..{len(ds) - 1})")
    keys = [ds.resolve_camera(v, camera_map) for v in views] if views else list(dict.fromkeys(ds.cameras.values()))
    ep = ds.episodes[episode]
    picks = np.unique(np.linspace(0, ep.length - 1, num=min(frames, ep.length)).round().astype(int))
    rows = [np.concatenate([ds.frames(episode, k)[t] for t in picks], axis=1) for k in keys]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    img = Image.fromarray(np.concatenate(rows, axis=0))
    img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    header = Image.new("RGB", (img.width, 14), "white")
    ImageDraw.Draw(header).text((2, 1), f"ep {ep.index} ({ep.length} steps): {ep.instructions[0]}"[:120], fill="black")
    out = Image.new("RGB", (img.width, img.height + 14), "white")
    out.paste(header, (0, 0))
    out.paste(img, (0, 14))
    return out


def save_strip(ds: LeRobotDataset, out: str | Path, **kwargs) -> Path:
    from harness.io import atomic_write

    img = episode_strip(ds, **kwargs)
    return atomic_write(out, lambda tmp: img.save(tmp, format="PNG"))
