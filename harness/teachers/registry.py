"""Teachers by name: `load_teacher("cosmos3-nano", weights_dir, views=..., layer=24)`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from harness.errors import ThawError

if TYPE_CHECKING:
    from harness.teachers.base import Teacher

# the depth the paper's teachers have (Sec. III): what a --layer outside a folder's own depth is told
PAPER_DEPTH = {"cosmos3-nano": "36 LM layers (Qwen3-VL-8B)", "fast-wam": "30 DiT blocks (Wan2.2-TI2V-5B)",
               "vjepa2-ac": "24 predictor blocks (ViT-g AC predictor)"}

# name -> (what it is, default layer); the paper's three teachers and the harness's own two
TEACHERS = {
    "cosmos3-nano": ("Qwen3-VL-architecture reasoner, LM layer image tokens mean-pooled per view", 24),
    "vjepa2-ac": ("V-JEPA 2-AC action-conditioned predictor hidden, present frame pooled per view", "predictor_norm"),
    "fast-wam": ("Wan2.2-style video DiT, frame-0 hidden state at a middle layer, pooled per view", 15),
    "thaw-wm": ("harness-trained action-conditioned world model, encoder latent per view", "latent"),
    "thaw-control": ("harness-trained same-size autoencoder (no future target), encoder latent", "latent"),
}


def check_layer(name: str, weights: str | Path, layer=None):
    """The layer to read, checked against the depth the folder's config gives (no weight is read), so a
    layer the teacher does not have is refused, naming the valid range, before anything is built or
    written. -> the layer (the teacher's default for None)."""
    if name not in TEACHERS:
        raise ThawError(f"unknown teacher '{name}'; choose one of {', '.join(TEACHERS)}")
    if weights is None or not Path(weights).expanduser().is_dir():
        raise ThawError(f"teacher weights folder '{weights}' does not exist")
    folder = Path(weights).expanduser()
    layer = TEACHERS[name][1] if layer is None else layer
    paper = f"; the paper's teacher has {PAPER_DEPTH[name]}" if name in PAPER_DEPTH else ""
    if name == "cosmos3-nano":
        from harness.models.backbone import resolve_layer

        depth = _config_depth(folder / "config.json", ("text_config", "llm_config"), "num_hidden_layers")
        if depth is not None:
            try:
                resolve_layer(layer, depth, "--layer")
            except ThawError as exc:
                raise ThawError(f"teacher {name} in '{folder}': {exc}{paper}") from None
    elif name == "fast-wam":
        depth = _config_depth(folder / "transformer" / "config.json", (), "num_layers")
        if not isinstance(layer, int) or isinstance(layer, bool) or (depth is not None and not 1 <= layer <= depth):
            valid = f"1..{depth}" if depth is not None else "1..num_layers"
            raise ThawError(f"teacher {name} in '{folder}' has {depth or 'num_layers'} DiT blocks: --layer {layer!r} "
                            f"is none of them (use a block {valid}){paper}")
    elif name == "vjepa2-ac":
        from harness.teachers.vjepa2_ac import predictor_depth

        # its depth is the predictor's block count, read from the checkpoint's keys (memory-mapped)
        depth = predictor_depth(folder)
        if layer != "predictor_norm" and not (isinstance(layer, int) and not isinstance(layer, bool) and layer >= 1
                                              and (depth is None or layer <= depth)):
            raise ThawError(f"teacher {name} in '{folder}' has {depth or 'depth'} predictor blocks: --layer {layer!r} "
                            f"is none of them (use predictor_norm or a block 1..{depth or 'depth'}){paper}")
    elif layer != "latent":  # it has one layer to read: any other would be stamped "latent" silently
        raise ThawError(f"teacher {name} has one readable layer, 'latent'; --layer {layer!r} names none of its layers")
    return layer


def _config_depth(path: Path, sections: tuple[str, ...], key: str) -> int | None:
    """A depth from a model's config.json (in the first of `sections` present, else at the top), or None
    where the file says nothing readable about it (the loader then reports what is wrong)."""
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict):
        return None
    for section in sections:
        if isinstance(data.get(section), dict) and key in data[section]:
            data = data[section]
            break
    depth = data.get(key)
    return depth if isinstance(depth, int) and not isinstance(depth, bool) and depth >= 1 else None


def load_teacher(name: str, weights: str | Path, views, layer=None, clip_frames: int = 1,
                 dtype: str = "float32") -> Teacher:
    layer = check_layer(name, weights, layer)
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

    teacher = WorldModelTeacher.from_pretrained(weights)
    if teacher.info.name != name:
        raise ThawError(f"'{weights}' holds a {teacher.info.name} teacher, not {name}")
    return teacher
