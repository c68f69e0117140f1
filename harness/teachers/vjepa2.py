"""V-JEPA 2 teacher: the predictor's pre-projection hidden state (after its final LayerNorm,
before `proj`), mean-pooled over the predicted tokens of the current frame's tubelet, per view
(paper: V-JEPA2-AC, D_t = 1024).

Each view's clip (the last T frames, current last) is encoded on its own. The predictor sees
every encoder token as context and predicts every position; the tokens of the last tubelet
are the present. `transformers` implements the V-JEPA 2 encoder and mask predictor but not the
action-conditioned (AC) predictor blocks of the paper's checkpoint, so the actions are not read.
"""

from __future__ import annotations

from pathlib import Path

import torch

from harness.errors import ThawError
from harness.teachers.base import Teacher, TeacherInfo, as_tensor, to_float_frames, weights_digest

IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


class VJEPA2Teacher(Teacher):
    def __init__(self, model, clip_frames: int, name: str, digest: str):
        self.model = model.eval()
        cfg = model.config
        self.crop = int(cfg.crop_size)
        self.tubelet = int(cfg.tubelet_size)
        self.grid = self.crop // int(cfg.patch_size)
        reads = ("clip",) if clip_frames > 1 else ()
        self.info = TeacherInfo(name=name, layer="predictor_norm", dim=int(cfg.pred_hidden_size), reads=reads,
                                clip_frames=clip_frames, weights=digest)

    @classmethod
    def from_pretrained(cls, folder: str | Path, clip_frames: int = 1, name: str = "vjepa2-ac") -> VJEPA2Teacher:
        from transformers import VJEPA2Model

        folder = Path(folder).expanduser()
        if not (folder / "config.json").is_file():
            raise ThawError(f"'{folder}' is not a V-JEPA 2 model folder (no config.json)")
        return cls(VJEPA2Model.from_pretrained(str(folder)), clip_frames, name, weights_digest(folder))

    def _clip(self, batch) -> torch.Tensor:
        if self.info.clip_frames > 1:
            clip = as_tensor(batch["clip"])  # [B, V, T, H, W, 3]
            if clip.shape[2] != self.info.clip_frames:
                raise ThawError(f"teacher {self.info.name} wants clips of {self.info.clip_frames} frames, got {clip.shape[2]}")
            return clip
        return as_tensor(batch["images"]).unsqueeze(2)

    def _features(self, batch):
        clip = self._clip(batch)
        B, V, T, H, W = clip.shape[:5]
        if (H, W) != (self.crop, self.crop):
            # positions are computed from crop_size, not from the input: a mismatch is silently wrong
            raise ThawError(f"teacher {self.info.name}: frames are {H}x{W} but the model's crop_size is {self.crop}; "
                            f"they must match")
        video = to_float_frames(clip.reshape(B * V, T, H, W, 3), IMAGENET_MEAN, IMAGENET_STD)
        captured = []
        hook = self.model.predictor.proj.register_forward_pre_hook(lambda mod, args: captured.append(args[0]))
        try:
            self.model(pixel_values_videos=video.to(next(self.model.parameters()).dtype))
        finally:
            hook.remove()
        hidden = captured[0]  # [B*V, N_target, D_pred], target order = (t, h, w) token order
        present = hidden[:, -self.grid * self.grid:]  # tokens of the last tubelet
        return present.float().mean(dim=1).view(B, V, -1)
