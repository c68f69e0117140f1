"""Teachers by name: `load_teacher("cosmos3-nano", weights_dir, views=..., layer=24)`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from harness.errors import ThawError

if TYPE_CHECKING:
    from harness.teachers.base import Teacher

# name -> (what it is, default layer); the paper's three teachers and the harness's own two
TEACHERS = {
    "cosmos3-nano": ("Qwen3-VL-architecture reasoner, LM layer image tokens mean-pooled per view", 24),
    "vjepa2-ac": ("V-JEPA 2-AC action-conditioned predictor hidden, present frame pooled per view", "predictor_norm"),
    "fast-wam": ("Wan2.2-style video DiT, frame-0 hidden state at a middle layer, pooled per view", 15),
    "thaw-wm": ("harness-trained action-conditioned world model, encoder latent per view", "latent"),
    "thaw-control": ("harness-trained same-size autoencoder (no future target), encoder latent", "latent"),
}


def load_teacher(name: str, weights: str | Path, views, layer=None, clip_frames: int = 1,
                 dtype: str = "float32") -> Teacher:
    if name not in TEACHERS:
        raise ThawError(f"unknown teacher '{name}'; choose one of {', '.join(TEACHERS)}")
    if weights is None or not Path(weights).expanduser().is_dir():
        raise ThawError(f"teacher weights folder '{weights}' does not exist")
    layer = TEACHERS[name][1] if layer is None else layer
    from harness import integrity

    # a folder the harness wrote (thaw teacher train / init, a sweep's tiny teachers) lists its files'
    # digests: each is checked before a weight is read. A published checkpoint carries none and is read as is.
    integrity.verify_tree(Path(weights).expanduser(), "teacher file")
    if name == "cosmos3-nano":
        from harness.teachers.qwen_vl import QwenVLReasonerTeacher

        return QwenVLReasonerTeacher.from_pretrained(weights, views, layer=layer, dtype=dtype)
    if name == "vjepa2-ac":
        from harness.teachers.vjepa2 import VJEPA2Teacher

        return VJEPA2Teacher.from_pretrained(weights, clip_frames=clip_frames, layer=layer)
    if name == "fast-wam":
        from harness.teachers.fast_wam import FastWAMTeacher

        return FastWAMTeacher.from_pretrained(weights, layer=layer)
    from harness.teachers.world_model import WorldModelTeacher

    if layer != "latent":  # it has one layer to read: any other would be stamped "latent" silently
        raise ThawError(f"teacher {name} has one readable layer, 'latent'; --layer {layer!r} names none of its layers")
    teacher = WorldModelTeacher.from_pretrained(weights)
    if teacher.info.name != name:
        raise ThawError(f"'{weights}' holds a {teacher.info.name} teacher, not {name}")
    return teacher
