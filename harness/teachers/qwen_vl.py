"""Cosmos3-Nano reasoner teacher: a Qwen3-VL-architecture VLM, LM layer `layer`, image tokens
mean-pooled per view (paper: layer 24 of the Qwen3-VL-8B tower, D_t = 4096).

Built on the student's own `VLBackbone` (same input layout: one framed image-token run per
view, then the instruction), so the spans pooled here are exactly those the student pools.
Image tokens come before the instruction and attention is causal, so the feature depends on
the frames only.
"""

from __future__ import annotations

from pathlib import Path

from harness.config_schema import BackboneConfig, ModelConfig
from harness.errors import ThawError
from harness.models.backbone import VLBackbone, resolve_layer
from harness.models.spans import pool_views
from harness.teachers.base import Teacher, TeacherInfo, as_tensor, read_json, weights_digest

MODEL_TYPES = {"qwen3_vl": "qwen3_vl", "qwen3_5": "qwen3_5", "internvl": "internvl"}


class QwenVLReasonerTeacher(Teacher):
    def __init__(self, backbone: VLBackbone, layer: int | str, name: str, digest: str):
        self.backbone = backbone.eval()
        self.layer_index = resolve_layer(layer, backbone.num_layers, "teacher.layer")
        self.info = TeacherInfo(name=name, layer=layer, dim=backbone.hidden_size, weights=digest)

    @classmethod
    def from_pretrained(cls, folder: str | Path, views, layer: int | str = 24, dtype: str = "float32",
                        name: str = "cosmos3-nano") -> QwenVLReasonerTeacher:
        folder = Path(folder).expanduser()
        model_type = read_json(folder / "config.json").get("model_type")
        if model_type not in MODEL_TYPES:
            raise ThawError(f"'{folder}' holds a {model_type} model; the reasoner teacher needs one of {', '.join(MODEL_TYPES)}")
        cfg = ModelConfig(backbone=BackboneConfig(family=MODEL_TYPES[model_type], weights=str(folder), dtype=dtype),
                          views=tuple(views))
        return cls(VLBackbone.build(cfg), layer, name, weights_digest(folder))

    def _features(self, batch):
        images = as_tensor(batch["images"])
        instructions = batch.get("instruction") or [""] * images.shape[0]
        inputs = {k: v.to(self.device) for k, v in self.backbone.encode(images, list(instructions)).items()}
        hidden = self.backbone(inputs)[self.layer_index]
        return pool_views(hidden, self.backbone.view_masks(inputs["input_ids"]))
