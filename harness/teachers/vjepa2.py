"""V-JEPA 2-AC teacher: the action-conditioned predictor's hidden state of the present frame's tokens,
mean-pooled per view (paper: V-JEPA2-AC, D_t = 1024, the predictor width, read from the checkpoint).

Folder layout: the V-JEPA 2 encoder as `transformers` saves it (`config.json` + weights; the AC
predictor was post-trained on this frozen encoder) and one `*.pt` holding the post-trained
predictor in the released state-dict layout (`{"predictor": {"module.predictor_embed.weight": ...}}`,
see `harness.teachers.vjepa2_ac`).

As in V-JEPA 2-AC, each frame is encoded on its own (repeated to fill one tubelet) and its tokens,
layer-normalised without affine parameters, are one context step, preceded by that step's action and
robot-state tokens. The samples carry the state of the present frame and the action chunk from it,
so the predictor reads one step: the present frame with its state and the action about to be taken
(the first of the chunk), and predicts the next frame. The feature is read at `layer`:
"predictor_norm" (the input of `predictor_proj`, the default) or after block 1..depth.
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch.nn.functional as F

from harness.errors import ThawError
from harness.teachers.base import Teacher, TeacherInfo, as_tensor, to_float_frames, weights_digest
from harness.teachers.vjepa2_ac import checkpoint_file, load_predictor, read_config

IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def _check_layer(layer, depth: int) -> None:
    if layer != "predictor_norm" and not (isinstance(layer, int) and not isinstance(layer, bool) and 1 <= layer <= depth):
        raise ThawError(f"teacher.layer={layer!r} is not a V-JEPA 2-AC layer: this predictor has {depth} blocks, use "
                        f"predictor_norm or a block 1..{depth}")


class VJEPA2Teacher(Teacher):
    def __init__(self, encoder, predictor, layer: int | str, name: str, digest: str):
        self.encoder, self.predictor = encoder.eval(), predictor.eval()
        cfg = encoder.config
        self.crop, self.tubelet = int(cfg.crop_size), int(cfg.tubelet_size)
        self.grid = self.crop // int(cfg.patch_size)
        pc = predictor.cfg
        if int(cfg.hidden_size) != pc.embed_dim:
            raise ThawError(f"teacher {name}: the encoder is {cfg.hidden_size} wide but the AC predictor reads "
                            f"{pc.embed_dim}-wide tokens; they are not one V-JEPA 2-AC model")
        _check_layer(layer, pc.depth)
        self.layer = layer
        self.info = TeacherInfo(name=name, layer=layer, dim=pc.width, reads=("actions", "state"), weights=digest,
                                version="2")

    @classmethod
    def from_pretrained(cls, folder: str | Path, clip_frames: int = 1, layer: int | str | None = None,
                        name: str = "vjepa2-ac") -> VJEPA2Teacher:
        from transformers import VJEPA2Model

        folder = Path(folder).expanduser()
        if not (folder / "config.json").is_file():
            raise ThawError(f"'{folder}' is not a V-JEPA 2-AC folder (no encoder config.json)")
        if clip_frames != 1:
            raise ThawError(f"teacher {name}: clip_frames={clip_frames}, but the AC predictor reads one context step "
                            "(the present frame with its state and action; the samples carry no past actions): "
                            "set clip_frames: 1")
        predictor = load_predictor(folder)
        layer = "predictor_norm" if layer is None else layer
        _check_layer(layer, predictor.cfg.depth)  # before the encoder (the larger half) is read
        encoder = VJEPA2Model.from_pretrained(str(folder))
        return cls(encoder, predictor, layer, name, weights_digest(folder))

    def _features(self, batch):
        images = as_tensor(batch["images"])
        B, V, H, W = images.shape[:4]
        if (H, W) != (self.crop, self.crop):
            # positions are computed from crop_size, not from the input: a mismatch is silently wrong
            raise ThawError(f"teacher {self.info.name}: frames are {H}x{W} but the model's crop_size is {self.crop}; "
                            f"they must match")
        dim = self.predictor.cfg.action_dim
        actions, state = as_tensor(batch["actions"]), as_tensor(batch["state"])
        if actions.shape[-1] != dim or state.shape[-1] != self.predictor.state_encoder.in_features:
            raise ThawError(f"teacher {self.info.name}: the predictor reads {dim}-D actions and "
                            f"{self.predictor.state_encoder.in_features}-D states, the samples give "
                            f"{actions.shape[-1]}-D actions and {state.shape[-1]}-D states")
        dtype = next(self.encoder.parameters()).dtype
        frames = to_float_frames(images.flatten(0, 1), IMAGENET_MEAN, IMAGENET_STD)  # [B*V, 3, H, W]
        video = frames.unsqueeze(1).expand(-1, self.tubelet, -1, -1, -1)  # one frame fills one tubelet
        tokens = self.encoder(pixel_values_videos=video.to(dtype), skip_predictor=True).last_hidden_state
        tokens = F.layer_norm(tokens, tokens.shape[-1:])
        step_action = actions[:, :1] if actions.ndim == 3 else actions[:, None]  # [B, 1, A]: the next action
        a = step_action.to(dtype).repeat_interleave(V, dim=0)
        s = state.to(dtype)[:, None].repeat_interleave(V, dim=0)
        hidden = self.predictor.hidden(tokens, a, s, self.grid, self.grid, self.layer)  # [B*V, h*w, width]
        return hidden.float().mean(dim=1).view(B, V, -1)


def checkpoint_dim(folder: str | Path) -> int:
    """D_t of a V-JEPA 2-AC weights folder: its predictor width, read from the checkpoint's shapes."""
    path = checkpoint_file(folder)
    stat = path.stat()
    return _width(str(Path(folder).expanduser().resolve()), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=32)
def _width(folder: str, mtime_ns: int, size: int) -> int:  # once per file version: a plan has many cells
    return read_config(folder).width


def check_declared_dim(weights: str | Path, declared: int | None, where: str) -> None:
    """Plan-time check: a spec that declares another D_t than the checkpoint's width fails before any
    job runs (a missing folder is left to the cache stage, which says so)."""
    folder = Path(weights).expanduser()
    if declared is None or not folder.is_dir():
        return
    try:
        checkpoint_file(folder)
    except ThawError:
        return  # not built yet (a dry run's tiny teacher) or not a checkpoint folder: the cache stage says which
    width = checkpoint_dim(folder)
    if int(declared) != width:
        raise ThawError(f"{where}: align.teacher_dim={declared} but the vjepa2-ac checkpoint in '{folder}' is "
                        f"{width} wide (its D_t); set align.teacher_dim: {width}")
