"""The teacher interface: frames of one sample's views in, one pooled vector per view out.

A teacher is frozen and deterministic: `features` runs under no_grad in eval mode and the
same input gives bit-identical output. It reads a batch dict of
    images       uint8 [B, V, H, W, 3]        the current frame of every view (always present)
    clip         uint8 [B, V, T, H, W, 3]     the last T frames, the current one last (if `reads` has it)
    actions      float [B, T, A]              actions around the frame (if `reads` has it)
    instruction  list of B strings
and returns float32 [B, V, dim]. `info` says what it is, for the cache fingerprint.
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from harness.errors import ThawError


@dataclass(frozen=True)
class TeacherInfo:
    name: str  # registry name, e.g. "cosmos3-nano"
    layer: int | str  # where the feature is read, as configured (e.g. 24, "predictor_norm")
    dim: int  # D_t per view
    reads: tuple[str, ...] = ("images",)  # batch keys it needs besides images/instruction
    clip_frames: int = 1  # T of `clip` it wants (1: the current frame only)
    weights: str = ""  # digest of the weights folder (config + file sizes), for the fingerprint
    version: str = "1"  # bump when the feature extraction code changes what it returns
    text: str = ""  # how the instruction is read, where a teacher can read it ("" for teachers that never do)

    def to_dict(self) -> dict:
        return asdict(self)


ARRAY_INPUTS = ("images", "clip", "state", "actions")  # what a teacher may read, moved to its device


class Teacher(ABC):
    info: TeacherInfo
    device = torch.device("cpu")

    def to(self, device: str | torch.device, dtype: torch.dtype | None = None) -> Teacher:
        """Put the teacher's modules on `device` (in `dtype`, if given); `features` then moves every
        input there too, and returns float32 features on the CPU for the cache writer."""
        self.device = torch.device(device)
        for value in vars(self).values():
            if isinstance(value, torch.nn.Module):
                value.to(device=self.device, dtype=dtype) if dtype is not None else value.to(self.device)
        return self

    @abstractmethod
    def _features(self, batch: dict) -> torch.Tensor:
        """float [B, V, dim]; called under no_grad."""

    @torch.no_grad()
    def features(self, batch: dict) -> torch.Tensor:
        images = batch["images"]
        if images.ndim != 5 or images.shape[-1] != 3:
            raise ThawError(f"teacher {self.info.name}: images must be uint8 [B, V, H, W, 3], got {tuple(images.shape)}")
        for key in self.info.reads:
            if key not in batch:
                raise ThawError(f"teacher {self.info.name} reads '{key}' but the samples do not provide it")
        on_device = {k: as_tensor(v).to(self.device) if k in ARRAY_INPUTS else v for k, v in batch.items()}
        out = self._features(on_device).float().cpu()
        B, V = images.shape[:2]
        if out.shape != (B, V, self.info.dim):
            raise RuntimeError(f"teacher {self.info.name} returned {tuple(out.shape)}, expected {(B, V, self.info.dim)}")
        return out


def weights_digest(folder: str | Path) -> str:
    """Identity of a weights folder without hashing gigabytes: config files' bytes + weight file sizes."""
    folder = Path(folder)
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if not p.is_file():
            continue
        rel = p.relative_to(folder).as_posix()
        if p.suffix == ".json":
            h.update(rel.encode() + p.read_bytes())
        elif p.suffix in (".safetensors", ".bin", ".pt"):
            h.update(f"{rel}:{p.stat().st_size}".encode())
    return h.hexdigest()[:16]


def read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ThawError(f"'{path.parent}' is not a model folder (no {path.name})") from None


def to_float_frames(frames: torch.Tensor, mean, std) -> torch.Tensor:
    """uint8 [..., H, W, 3] -> normalised float [..., 3, H, W]."""
    x = torch.as_tensor(frames).float().div(255.0).movedim(-1, -3)
    mean = torch.tensor(mean, device=x.device).view(3, 1, 1)
    std = torch.tensor(std, device=x.device).view(3, 1, 1)
    return (x - mean) / std


def as_tensor(x) -> torch.Tensor:
    return x if torch.is_tensor(x) else torch.as_tensor(x)
