"""Writing caches: from arrays (`write_cache`), chunk by chunk with resume (`ChunkedCacheWriter`),
and by merging shards built by separate jobs (`merge_caches`).

Every path ends in `_commit_folder`: the files are written into a hidden temp folder beside
the target, meta.json last, then the folder is renamed into place, so a killed writer never
leaves something `FeatureCache.open` would accept.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
import uuid
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from harness.cache.format import (
    DTYPES,
    FEATURES,
    FORMAT_VERSION,
    INDEX,
    META,
    CacheFormatError,
    atomic_write_bytes,
    atomic_write_json,
    pack_keys,
    unpack_key,
)
from harness.cache.reader import FeatureCache
from harness.errors import ThawError
from harness.io import read_json_file

BLOCK_ROWS = 8192  # rows per streamed write block: bounded memory at paper scale
BUILD_SPEC, CHUNKS = "building.json", "chunks"


def _check_dtype(dtype: str) -> np.dtype:
    if dtype not in DTYPES:
        raise ThawError(f"cache dtype must be one of {', '.join(DTYPES)}, got '{dtype}'")
    return np.dtype(DTYPES[dtype])


def remove_leftovers(path: Path) -> None:
    """Remove what a killed commit of `path` left beside it (its temporary and old copies): the next
    commit's caller holds the folder's claim, so no other writer is using them."""
    for prefix in (f".{path.name}.tmp-", f".{path.name}.old-"):
        for p in path.parent.glob(f"{glob.escape(prefix)}*"):
            shutil.rmtree(p, ignore_errors=True)


def _first_duplicate(sorted_keys: np.ndarray) -> tuple[int, int] | None:
    dup = np.nonzero(sorted_keys[1:] == sorted_keys[:-1])[0]
    return unpack_key(sorted_keys[dup[0]]) if dup.size else None


def _commit_folder(path: Path, sorted_keys: np.ndarray, blocks: Iterator[np.ndarray], views: list[str],
                   teacher_dim: int, dtype: str, fingerprint: dict, extra_meta: dict | None = None) -> Path:
    """Write a cache folder atomically from sorted packed keys and feature blocks in row order."""
    np_dtype = _check_dtype(dtype)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        h, written = hashlib.sha256(), 0
        with open(tmp / FEATURES, "wb") as f:
            for block in blocks:
                block = np.ascontiguousarray(block, dtype=np_dtype)
                if block.shape[1:] != (len(views), teacher_dim):
                    raise ThawError(f"feature block of shape {block.shape[1:]}, expected ({len(views)}, {teacher_dim})")
                data = block.tobytes()
                h.update(data)
                f.write(data)
                written += block.shape[0]
            f.flush()
            os.fsync(f.fileno())
        if written != len(sorted_keys):
            raise ThawError(f"wrote {written} feature rows for {len(sorted_keys)} keys")
        index = np.stack([sorted_keys >> 32, sorted_keys & 0xFFFFFFFF], axis=1).astype(np.int64)
        with open(tmp / INDEX, "wb") as f:
            np.save(f, index, allow_pickle=False)
        meta = {
            "format_version": FORMAT_VERSION,
            "rows": int(len(sorted_keys)),
            "views": list(views),
            "teacher_dim": int(teacher_dim),
            "dtype": dtype,
            "fingerprint": fingerprint,
            "features_bytes": (tmp / FEATURES).stat().st_size,
            "features_sha256": h.hexdigest(),
            "index_bytes": (tmp / INDEX).stat().st_size,
            "index_sha256": hashlib.sha256((tmp / INDEX).read_bytes()).hexdigest(),
            **(extra_meta or {}),
        }
        atomic_write_json(tmp / META, meta)
        if path.exists():  # replace an old cache: move it aside first so the swap is two renames
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _resolve_views(views, fingerprint: dict, n: int) -> list[str]:
    views = views if views is not None else fingerprint.get("views")
    views = list(views) if views is not None else [f"view{i}" for i in range(n)]
    if len(views) != n:
        raise ThawError(f"{len(views)} view names for features with {n} views")
    return views


def _sorted_blocks(keys: np.ndarray, features: np.ndarray, twice: str):
    """(packed keys in ascending order, that order's feature rows in BLOCK_ROWS blocks); a key given
    twice is refused with `twice`, a message with a {key} field."""
    packed = pack_keys(keys[:, 0], keys[:, 1])
    order = np.argsort(packed, kind="stable")
    packed = packed[order]
    if (dup := _first_duplicate(packed)) is not None:
        raise ThawError(twice.format(key=f"key (trajectory {dup[0]}, base index {dup[1]})"))
    return packed, (features[order[i:i + BLOCK_ROWS]] for i in range(0, len(order), BLOCK_ROWS))


def write_cache(path: str | Path, keys, features, fingerprint: dict, views=None, dtype: str = "float16") -> Path:
    """Write a cache from arrays: keys int [N, 2] (trajectory_id, base_index), features [N, V, D]."""
    keys = np.asarray(keys, dtype=np.int64)
    features = np.asarray(features)
    if keys.ndim != 2 or keys.shape[1] != 2 or features.ndim != 3 or features.shape[0] != keys.shape[0]:
        raise ThawError(f"write_cache needs keys [N, 2] and features [N, V, D]; got {keys.shape} and {features.shape}")
    packed, blocks = _sorted_blocks(keys, features, "{key} appears twice")
    views = _resolve_views(views, fingerprint, features.shape[1])
    return _commit_folder(Path(path), packed, blocks, views, features.shape[2], dtype, dict(fingerprint))


def merge_caches(shards: Iterable[str | Path], out: str | Path) -> Path:
    """Merge shard caches (same fingerprint, disjoint keys) into one cache sorted by key."""
    caches = [FeatureCache.open(p) for p in shards]
    if not caches:
        raise ThawError("no shards to merge")
    first = caches[0]
    for c in caches[1:]:
        for field in ("views", "teacher_dim", "dtype"):
            if c.meta[field] != first.meta[field]:
                raise ThawError(f"shard {c.path} has {field}={c.meta[field]!r}, shard {first.path} has {first.meta[field]!r}")
        try:
            c.check(first.fingerprint)
        except ThawError as exc:
            raise ThawError(f"shards disagree: {exc}") from None
        if set(c.fingerprint) != set(first.fingerprint):
            raise ThawError(f"shards {first.path} and {c.path} have different fingerprint fields")
    shard_info = [c.meta.get("shard") for c in caches]
    if all(s is not None for s in shard_info):
        counts = {s[1] for s in shard_info}
        got = sorted(s[0] for s in shard_info)
        if len(counts) == 1 and got != list(range(counts.pop())):
            raise ThawError(f"shards to merge are {got} of {shard_info[0][1]}: some are missing or repeated")
    all_keys = np.concatenate([c._keys for c in caches])
    owner = np.concatenate([np.full(len(c), i, np.int64) for i, c in enumerate(caches)])
    local = np.concatenate([np.arange(len(c), dtype=np.int64) for c in caches])
    order = np.argsort(all_keys, kind="stable")
    sorted_keys = all_keys[order]
    if (dup := _first_duplicate(sorted_keys)) is not None:
        raise ThawError(f"key (trajectory {dup[0]}, base index {dup[1]}) is in more than one shard")

    def blocks():
        for i in range(0, len(order), BLOCK_ROWS):
            sel = order[i:i + BLOCK_ROWS]
            block = np.empty((len(sel), len(first.views), first.teacher_dim), first.dtype)
            for s, c in enumerate(caches):
                m = owner[sel] == s
                if m.any():
                    block[m] = c.features[local[sel[m]]]
            yield block

    return _commit_folder(Path(out), sorted_keys, blocks(), list(first.views), first.teacher_dim,
                          first.meta["dtype"], first.fingerprint)


class ChunkedCacheWriter:
    """A resumable build of one cache (or one shard): chunks of rows land as atomic .npz files
    in `<folder>/chunks/`, named by the position of their first sample, and `finalize()` turns
    them into the cache. Re-opening the folder with the same spec resumes after the last
    complete chunk; a different spec (teacher, layer, range, ...) is refused.
    """

    def __init__(self, folder: str | Path, spec: dict):
        self.folder = Path(folder)
        self.spec = spec
        self.chunk_dir = self.folder / CHUNKS

    @classmethod
    def open(cls, folder: str | Path, *, fingerprint: dict, views, teacher_dim: int, dtype: str = "float16",
             positions: tuple[int, int], shard: tuple[int, int] | None = None) -> ChunkedCacheWriter:
        """`positions`: the [start, stop) range of sample positions this build covers."""
        _check_dtype(dtype)
        spec = {"fingerprint": fingerprint, "views": list(views), "teacher_dim": int(teacher_dim), "dtype": dtype,
                "positions": list(positions), "shard": list(shard) if shard else None}
        spec = json.loads(json.dumps(spec))  # normalise tuples -> lists for comparison
        folder = Path(folder)
        spec_path = folder / BUILD_SPEC
        if (folder / META).is_file() and not spec_path.is_file():
            raise ThawError(f"'{folder}' already holds a finished cache; pass --force to rebuild it")
        if spec_path.is_file():
            old = read_json_file(spec_path, "cache build spec")
            if not isinstance(old, dict):
                raise ThawError(f"cache build spec '{spec_path}' is damaged; pass --force to start the build over")
            for key in spec:
                if old.get(key) != spec[key]:
                    where = key
                    if key == "fingerprint":
                        where = next((f"fingerprint.{k}" for k in sorted(set(old[key]) | set(spec[key]))
                                      if old[key].get(k) != spec[key].get(k)), key)
                    raise ThawError(
                        f"'{folder}' holds an unfinished build with a different {where}; "
                        f"remove the folder or pass --force to start over"
                    )
        else:
            folder.mkdir(parents=True, exist_ok=True)
            atomic_write_json(spec_path, spec)
        (folder / CHUNKS).mkdir(exist_ok=True)
        return cls(folder, spec)

    def done(self) -> dict[int, int]:
        """Completed chunks: first position -> number of samples."""
        out = {}
        for p in self.chunk_dir.glob("chunk-*.npz"):
            start, count = (int(x) for x in p.stem.split("-")[1:3])
            out[start] = count
        return out

    def pending(self, chunk_size: int) -> list[tuple[int, int]]:
        """[start, stop) position ranges still to compute, in chunks of `chunk_size`."""
        lo, hi = self.spec["positions"]
        done = self.done()
        return [(s, min(s + chunk_size, hi)) for s in range(lo, hi, chunk_size) if s not in done]

    def write_chunk(self, start: int, keys, features) -> None:
        keys = np.asarray(keys, np.int64).reshape(-1, 2)
        features = np.asarray(features, dtype=DTYPES[self.spec["dtype"]])
        want = (len(keys), len(self.spec["views"]), self.spec["teacher_dim"])
        if features.shape != want:
            raise ThawError(f"chunk features have shape {features.shape}, expected {want}")
        import io

        buf = io.BytesIO()
        np.savez(buf, keys=keys, features=features)
        atomic_write_bytes(self.chunk_dir / f"chunk-{start:012d}-{len(keys):08d}.npz", buf.getvalue())

    def finalize(self) -> Path:
        """Turn the chunks into the cache (in this folder), once every position is covered."""
        lo, hi = self.spec["positions"]
        done = self.done()
        pos = lo
        while pos < hi:
            if pos not in done:
                raise ThawError(f"build in '{self.folder}' is incomplete: positions from {pos} are not computed yet")
            pos += done[pos]
        keys_list, feats_list = [], []
        for start in sorted(done):
            chunk = self.chunk_dir / f"chunk-{start:012d}-{done[start]:08d}.npz"
            try:
                with np.load(chunk, allow_pickle=False) as z:
                    keys_list.append(z["keys"])
                    feats_list.append(z["features"])
            except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
                raise ThawError(f"staged cache chunk '{chunk}' is damaged ({type(exc).__name__}: "
                                f"{str(exc)[:80]}); delete that file and re-run the build to recompute it") from None
        V, D = len(self.spec["views"]), self.spec["teacher_dim"]
        keys = np.concatenate(keys_list) if keys_list else np.zeros((0, 2), np.int64)
        feats = np.concatenate(feats_list) if feats_list else np.zeros((0, V, D), DTYPES[self.spec["dtype"]])
        packed, blocks = _sorted_blocks(keys, feats, "the dataset yields {key} twice")
        extra = {"shard": self.spec["shard"]} if self.spec["shard"] else None
        # the finished cache replaces the build folder (chunks and spec go with the old folder)
        return _commit_folder(self.folder, packed, blocks, self.spec["views"], D, self.spec["dtype"],
                              self.spec["fingerprint"], extra)


def is_finished(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / META).is_file() and not (folder / BUILD_SPEC).is_file()


__all__ = ["ChunkedCacheWriter", "CacheFormatError", "is_finished", "merge_caches", "write_cache"]
