"""A PyTorch dataset over a LeRobot dataset that yields the harness batch (`harness.batch`).

One sample is one frame t of one episode: the model views' images at t, the state at t, the
instruction, and the action chunk a[t : t+K]. Past the episode end the chunk repeats the last
action (LeRobot's convention) and `action_is_pad` marks those steps so a loss can skip them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import DataLoader, Dataset

from harness.batch import collate
from harness.data.lerobot_read import LeRobotDataset, dataset_fingerprint
from harness.data.stats import Normalizer
from harness.errors import ThawError


def parse_camera_map(entries: tuple[str, ...] | list[str]) -> dict[str, str]:
    """["agentview=image", "wrist=wrist_image"] -> {"agentview": "image", "wrist": "wrist_image"}."""
    out = {}
    for e in entries:
        view, sep, cam = e.partition("=")
        if not sep or not view or not cam:
            raise ThawError(f"data.camera_keys entry '{e}' must look like VIEW=CAMERA, e.g. wrist=wrist_image")
        out[view] = cam
    return out


class FrameDataset(Dataset):
    def __init__(self, source: LeRobotDataset, views: tuple[str, ...], chunk: int, image_size: int | None = None,
                 camera_map: dict[str, str] | None = None, state_norm: str = "none", action_norm: str = "none"):
        self.source = source
        self.views = tuple(views)
        self.camera_keys = [source.resolve_camera(v, camera_map) for v in self.views]
        self.chunk, self.image_size = chunk, image_size
        stats = source.stats()
        self.state_normalizer = Normalizer(stats[source.state_key], state_norm)
        self.action_normalizer = Normalizer(stats[source.action_key], action_norm)
        lengths = np.array([e.length for e in source.episodes])
        self._episode = np.repeat(np.arange(len(lengths)), lengths)
        self._frame = np.concatenate([np.arange(n) for n in lengths]) if len(lengths) else np.zeros(0, int)

    def __len__(self) -> int:
        return len(self._episode)

    @property
    def fingerprint(self) -> str:
        """The source dataset's identity and version (harness.data.lerobot_read.dataset_fingerprint)."""
        return self.source.fingerprint

    def trajectory_ids(self) -> np.ndarray:
        """Trajectory id of every sample, without decoding any frame (for held-out splits)."""
        index = np.array([e.index for e in self.source.episodes], dtype=np.int64)
        return index[self._episode]

    def _image(self, frame: np.ndarray) -> np.ndarray:
        s = self.image_size
        if s is None or frame.shape[:2] == (s, s):
            return frame
        return np.asarray(Image.fromarray(frame).resize((s, s), Image.BILINEAR))

    def __getitem__(self, i: int) -> dict:
        e, t = int(self._episode[i]), int(self._frame[i])
        ep = self.source.episodes[e]
        steps = np.arange(t, t + self.chunk)
        pad = steps >= ep.length
        actions = ep.action[np.minimum(steps, ep.length - 1)]
        return {
            "images": np.stack([self._image(self.source.frames(e, k)[t]) for k in self.camera_keys]),
            "instruction": ep.instructions[t],
            "state": self.state_normalizer.normalize(ep.state[t]),
            "actions": self.action_normalizer.normalize(actions),
            "action_is_pad": pad,
            "trajectory_id": ep.index,
            "base_index": int(ep.frame_index[t]),
        }


def make_loader(dataset: FrameDataset, batch_size: int, seed: int = 0, shuffle: bool = True, drop_last: bool = False,
                num_workers: int = 0) -> DataLoader:
    """Order depends only on `seed` (and how many epochs were drawn): the shuffle uses its own generator."""
    g = torch.Generator().manual_seed(seed)
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, drop_last=drop_last, collate_fn=collate,
                      generator=g, num_workers=num_workers, persistent_workers=num_workers > 0)


def dataset_from_config(cfg, root: str | None = None) -> FrameDataset:
    """The FrameDataset a RunConfig describes: data.* for the source, model.* for views/sizes."""
    root = root or cfg.data.dataset
    if root is None:
        raise ThawError("no dataset folder: set data.dataset=PATH (make one with `thaw data generate`)")
    d = cfg.data
    source = LeRobotDataset(root, state_key=d.state_key, action_key=d.action_key, state_parts=d.state_parts,
                            action_parts=d.action_parts, state_sin_cos=d.state_sin_cos)
    return FrameDataset(source, cfg.model.views, cfg.model.head.chunk, cfg.model.image_size,
                        parse_camera_map(cfg.data.camera_keys), cfg.data.state_norm, cfg.data.action_norm)


def dataset_from_args(args):
    """(config, FrameDataset) of a verb's config arguments (`harness.cli.args.add_config_args`), with
    --dataset / --image-size folded into the overrides."""
    from harness.cli.args import load_from_args

    overrides = list(args.overrides)
    if getattr(args, "dataset", None):
        overrides.append(f"data.dataset={args.dataset}")
    if getattr(args, "image_size", None):
        overrides.append(f"model.image_size={args.image_size}")
    args.overrides = overrides
    cfg = load_from_args(args)
    return cfg, dataset_from_config(cfg)


def dataset_identity(root: str | Path) -> tuple[str, str]:
    """(name, version) of a LeRobot dataset folder: its resolved path and its reader's fingerprint."""
    return str(Path(root).resolve()), dataset_fingerprint(root)


def dataset_keys(dataset) -> np.ndarray:
    """int64 [N, 2] (trajectory_id, base_index) of every sample, without decoding frames when possible."""
    if hasattr(dataset, "_episode") and hasattr(dataset, "source"):
        eps = dataset.source.episodes
        traj = np.array([eps[e].index for e in dataset._episode], np.int64)
        base = np.array([eps[e].frame_index[t] for e, t in zip(dataset._episode, dataset._frame, strict=True)], np.int64)
        return np.stack([traj, base], 1)
    return np.array([(int(s["trajectory_id"]), int(s["base_index"])) for s in dataset], np.int64)
