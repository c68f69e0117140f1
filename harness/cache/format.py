"""On-disk layout of a feature cache folder, and the atomic file helpers both sides use.

    <cache>/meta.json      format version, rows, views, teacher_dim, dtype, fingerprint,
                           byte sizes and sha256 of the two data files (written LAST: a folder
                           without it is not a cache)
    <cache>/index.npy      int64 [rows, 2] (trajectory_id, base_index), sorted, unique
    <cache>/features.bin   raw C-order [rows, views, teacher_dim] of `dtype`, read by np.memmap

Rows are sorted by key so a lookup is one `searchsorted`, and any two builds of the same frames
(one pass, or shards merged) are byte-identical files.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from harness.errors import ThawError

FORMAT_VERSION = 1
META, INDEX, FEATURES = "meta.json", "index.npy", "features.bin"
DTYPES = {"float16": np.float16, "float32": np.float32}
# Keys are packed as trajectory_id * 2**32 + base_index into one sortable int64.
MAX_TRAJECTORY, MAX_INDEX = 2**31 - 1, 2**32 - 1


class CacheFormatError(ThawError):
    """A cache folder is missing, truncated, corrupted or of another format version."""


def pack_keys(trajectory_ids, base_indices) -> np.ndarray:
    t = np.asarray(trajectory_ids, dtype=np.int64).reshape(-1)
    b = np.asarray(base_indices, dtype=np.int64).reshape(-1)
    if t.shape != b.shape:
        raise ThawError(f"got {t.size} trajectory ids but {b.size} base indices")
    if t.size and (t.min() < 0 or t.max() > MAX_TRAJECTORY or b.min() < 0 or b.max() > MAX_INDEX):
        raise ThawError("trajectory ids must be in [0, 2^31) and base indices in [0, 2^32)")
    return (t << 32) | b


def unpack_key(key: int) -> tuple[int, int]:
    return int(key) >> 32, int(key) & MAX_INDEX


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def sha256_file(path: Path, block: int = 1 << 24) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def read_meta(folder: Path) -> dict:
    meta_path = folder / META
    if not folder.is_dir():
        raise CacheFormatError(f"feature cache '{folder}' does not exist")
    if not meta_path.is_file():
        raise CacheFormatError(
            f"'{folder}' is not a finished feature cache (no {META}); an interrupted build resumes with `thaw cache build`"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise CacheFormatError(f"{meta_path} is not valid JSON (corrupted cache)") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise CacheFormatError(
            f"{meta_path}: cache format version {meta.get('format_version')} is not the supported {FORMAT_VERSION}"
        )
    return meta
