"""Run a frozen teacher over a sample source once and write the feature cache (`thaw cache build`).

A sample source is a sequence (len + getitem) of dicts with images uint8 [V, H, W, 3],
trajectory_id, base_index, instruction, and `clip` [V, T, H, W, 3] / `actions` when the
teacher reads them; `harness.data.dataset.FrameDataset` (wrapped by `with_clips`) is one.
Shard i of n covers a contiguous range of positions, so n jobs can build in parallel and
`merge_caches` joins them; every chunk is committed atomically, so a killed build resumes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from harness.cache.writer import ChunkedCacheWriter, is_finished
from harness.errors import ThawError
from harness.locks import claim
from harness.teachers.base import Teacher


def code_version(teacher: Teacher) -> str:
    try:
        harness_version = version("thaw-harness")
    except PackageNotFoundError:
        harness_version = "unknown"
    return f"thaw-harness {harness_version}; {teacher.info.name} extraction v{teacher.info.version}"


def fingerprint(teacher: Teacher, views, dataset: str, dataset_version: str, dtype: str) -> dict:
    """What a training run must agree with before it reads a cache."""
    info = teacher.info
    return {"dataset": dataset, "dataset_version": dataset_version, "teacher": info.name, "layer": info.layer,
            "views": list(views), "teacher_dim": info.dim, "dtype": dtype, "clip_frames": info.clip_frames,
            "teacher_weights": info.weights, "code_version": code_version(teacher),
            **({"text": info.text} if info.text else {})}  # absent for teachers that never read text


def parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ThawError(f"--shard must look like I/N (e.g. 0/4), got '{text}'") from None
    if not 0 <= i < n:
        raise ThawError(f"--shard {text}: need 0 <= I < N")
    return i, n


def shard_folder(out: Path, shard: tuple[int, int]) -> Path:
    if shard[1] == 1:
        return out
    return out.parent / f"{out.name}.shards" / f"shard-{shard[0]:05d}-of-{shard[1]:05d}"


def _collate(samples: list[dict], reads: tuple[str, ...]) -> dict:
    batch = {"images": torch.from_numpy(np.stack([np.asarray(s["images"]) for s in samples])),
             "instruction": [s.get("instruction", "") for s in samples]}
    for key in reads:
        if key not in samples[0]:
            raise ThawError(f"the teacher reads '{key}' but the samples do not provide it")
        batch[key] = torch.from_numpy(np.stack([np.asarray(s[key]) for s in samples]))
    return batch


def build_cache(out: str | Path, teacher: Teacher, samples: Sequence[dict], views, *, dataset: str,
                dataset_version: str, dtype: str = "float16", batch_size: int = 16, chunk_size: int = 256,
                shard: tuple[int, int] = (0, 1), progress: bool = True) -> Path:
    """Build (or resume) one shard of the cache; with shard (0, 1) the whole cache at `out`."""
    out = Path(out)
    folder = shard_folder(out, shard)
    fp = fingerprint(teacher, views, dataset, dataset_version, dtype)
    if is_finished(folder):
        return _same_finished(folder, fp)  # re-running a finished build does nothing
    with claim(folder, "cache build"):  # one builder per folder; a second one is told so
        if is_finished(folder):  # finished while this process waited to start
            return _same_finished(folder, fp)
        return _build(folder, teacher, samples, views, dataset, dataset_version, dtype, batch_size, chunk_size,
                      shard, progress)


def _same_finished(folder: Path, fp: dict) -> Path:
    """A finished cache at `folder` is this build's result only if it was built from the same
    dataset, teacher, layer, views and dtype; another one is refused, never reported as built."""
    from harness.cache.format import read_meta

    have = json.loads(json.dumps(read_meta(folder).get("fingerprint", {})))
    want = json.loads(json.dumps(fp))
    # the key a person recognises first (which dataset, teacher, layer), not the first in alphabetical order
    first = ("dataset", "dataset_version", "teacher", "layer", "views", "teacher_dim", "dtype")
    keys = [k for k in first if k in have or k in want] + sorted((set(have) | set(want)) - set(first))
    diff = next((k for k in keys if have.get(k) != want.get(k)), None)
    if diff is not None:
        raise ThawError(f"'{folder}' already holds a finished cache built with {diff}={have.get(diff)!r}, this build "
                        f"has {diff}={want.get(diff)!r}; write it elsewhere or pass --force to replace it")
    return folder


def _build(folder: Path, teacher: Teacher, samples, views, dataset, dataset_version, dtype, batch_size,
           chunk_size, shard, progress) -> Path:
    n = len(samples)
    positions = (shard[0] * n // shard[1], (shard[0] + 1) * n // shard[1])
    fp = fingerprint(teacher, views, dataset, dataset_version, dtype)
    writer = ChunkedCacheWriter.open(folder, fingerprint=fp, views=views, teacher_dim=teacher.info.dim, dtype=dtype,
                                     positions=positions, shard=shard if shard[1] > 1 else None)
    pending = writer.pending(chunk_size)
    todo = sum(b - a for a, b in pending)
    bar = tqdm(total=positions[1] - positions[0], initial=positions[1] - positions[0] - todo, unit="frame",
               desc=f"{teacher.info.name} shard {shard[0]}/{shard[1]}", disable=not progress)
    with bar:
        for start, stop in pending:
            keys, feats = [], []
            for b0 in range(start, stop, batch_size):
                chunk = [samples[i] for i in range(b0, min(b0 + batch_size, stop))]
                feats.append(teacher.features(_collate(chunk, teacher.info.reads)).cpu().numpy())
                keys += [(int(s["trajectory_id"]), int(s["base_index"])) for s in chunk]
                bar.update(len(chunk))
            writer.write_chunk(start, np.asarray(keys, np.int64), np.concatenate(feats))
    return writer.finalize()


class with_clips(Sequence):  # noqa: N801 - reads as a function at call sites
    """Add `clip` [V, T, H, W, 3] (the last T frames, the first frame repeated before the episode start)
    to the samples of a `harness.data.dataset.FrameDataset`."""

    def __init__(self, dataset, clip_frames: int):
        self.dataset, self.T = dataset, clip_frames

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, i):
        ds = self.dataset
        sample = ds[i]
        if self.T > 1:
            e, t = int(ds._episode[i]), int(ds._frame[i])
            steps = np.maximum(np.arange(t - self.T + 1, t + 1), 0)
            sample["clip"] = np.stack([np.stack([ds._image(f) for f in ds.source.frames(e, k)[steps]])
                                       for k in ds.camera_keys])
        return sample
