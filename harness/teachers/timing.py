"""Teacher-pass throughput (frames/s) on random frames: what `thaw cache build` can reach."""

from __future__ import annotations

import time

import torch

from harness.teachers.registry import load_teacher


def teacher_throughput(name: str, weights: str, layer=None, batch_size: int = 8, image_size: int = 64,
                       views: int = 2, clip_frames: int = 1, iters: int = 5, device: str = "cpu") -> str:
    view_names = ("agentview", "wrist", "left", "right")[:views]
    teacher = load_teacher(name, weights, view_names, layer=layer, clip_frames=clip_frames)
    for attr in ("backbone", "model", "transformer", "vae"):
        if hasattr(teacher, attr):
            getattr(teacher, attr).to(device)
    g = torch.Generator().manual_seed(0)
    clip = torch.randint(0, 256, (batch_size, views, clip_frames, image_size, image_size, 3), dtype=torch.uint8,
                         generator=g)
    batch = {"images": clip[:, :, -1], "clip": clip, "instruction": ["pick up the cube"] * batch_size}
    teacher.features(batch)  # warm-up
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(iters):
        teacher.features(batch)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    dt = (time.perf_counter() - t) / iters
    return (f"teacher {name} (D_t={teacher.info.dim}, layer {teacher.info.layer}) on {device}: batch {batch_size} x "
            f"{views} views of {image_size}px: {dt * 1000:.1f} ms/batch, {batch_size / dt:,.1f} frames/s "
            f"({batch_size * views / dt:,.1f} view-images/s)")
