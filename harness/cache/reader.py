"""`FeatureCache`: the training-side view of a cache folder (see `harness.cache.format`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.cache.format import DTYPES, FEATURES, INDEX, CacheFormatError, pack_keys, read_meta, unpack_key
from harness.errors import ThawError


class FeatureCache:
    """Rows of teacher features keyed by (trajectory_id, base_index), memory-mapped read-only.

    Opening checks the files against meta.json (sizes, shapes, sorted unique index), so a
    truncated or half-copied cache fails here instead of returning garbage. `verify()` also
    re-hashes the data files. Picklable: a DataLoader worker re-opens the memmap itself.
    """

    def __init__(self, path: Path, meta: dict, keys: np.ndarray):
        self.path = path
        self.meta = meta
        self._keys = keys  # packed, sorted int64 [rows]
        self._features: np.memmap | None = None
        self._starts: np.ndarray | None = None  # built on first lookup

    # ---- opening ----------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | Path) -> FeatureCache:
        folder = Path(path).expanduser()
        meta = read_meta(folder)
        rows, views, dim, dtype = meta["rows"], meta["views"], meta["teacher_dim"], meta["dtype"]
        if dtype not in DTYPES:
            raise CacheFormatError(f"{folder}: unknown feature dtype '{dtype}'")
        feat_path, index_path = folder / FEATURES, folder / INDEX
        for p, size in ((feat_path, meta["features_bytes"]), (index_path, meta["index_bytes"])):
            actual = p.stat().st_size if p.is_file() else None
            if actual != size:
                what = "missing" if actual is None else f"{actual} bytes, expected {size}"
                raise CacheFormatError(f"{p} is {what}: the cache is truncated or incomplete; rebuild it")
        expected = rows * len(views) * dim * np.dtype(DTYPES[dtype]).itemsize
        if expected != meta["features_bytes"]:
            raise CacheFormatError(f"{folder}/meta.json is inconsistent: rows x views x dim does not match the file size")
        try:
            index = np.load(index_path, allow_pickle=False)
        except ValueError as exc:
            raise CacheFormatError(f"{index_path} is unreadable ({exc})") from None
        if index.dtype != np.int64 or index.shape != (rows, 2):
            raise CacheFormatError(f"{index_path} holds {index.dtype} {index.shape}, expected int64 ({rows}, 2)")
        keys = pack_keys(index[:, 0], index[:, 1])
        if rows > 1 and not np.all(keys[1:] > keys[:-1]):
            raise CacheFormatError(f"{index_path} is not sorted and unique: the cache is corrupted; rebuild it")
        return cls(folder, meta, keys)

    @property
    def features(self) -> np.memmap:
        """The whole [rows, views, teacher_dim] array, memory-mapped (opened on first use)."""
        if self._features is None:
            shape = (self.meta["rows"], len(self.views), self.teacher_dim)
            if self.meta["rows"] == 0:
                return np.zeros(shape, DTYPES[self.meta["dtype"]])
            self._features = np.memmap(self.path / FEATURES, dtype=DTYPES[self.meta["dtype"]], mode="r", shape=shape)
        return self._features

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_features"] = None  # memmaps are re-opened per process
        return state

    # ---- description ------------------------------------------------------------------------
    @property
    def teacher_dim(self) -> int:
        return int(self.meta["teacher_dim"])

    @property
    def views(self) -> tuple[str, ...]:
        return tuple(self.meta["views"])

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(DTYPES[self.meta["dtype"]])

    @property
    def fingerprint(self) -> dict:
        return dict(self.meta["fingerprint"])

    def __len__(self) -> int:
        return int(self.meta["rows"])

    def keys(self) -> np.ndarray:
        """int64 [rows, 2]: (trajectory_id, base_index) of every row, in row order."""
        return np.stack([self._keys >> 32, self._keys & 0xFFFFFFFF], axis=1)

    # ---- checks -----------------------------------------------------------------------------
    def check(self, expected: dict) -> None:
        """Refuse a cache built for another dataset/teacher/layer/...: names the first differing field."""
        fp = self.meta["fingerprint"]
        for field, want in expected.items():
            if field not in fp:
                raise ThawError(f"feature cache {self.path}: fingerprint has no field '{field}' (asked for {want!r})")
            have = fp[field]
            if _norm(have) != _norm(want):
                raise ThawError(
                    f"feature cache {self.path} was built with {field}={have!r}, but this run asks for {field}={want!r}"
                )

    def contains(self, trajectory_ids, base_indices) -> np.ndarray:
        keys = pack_keys(trajectory_ids, base_indices)
        pos = np.minimum(np.searchsorted(self._keys, keys), max(len(self._keys) - 1, 0))
        return (self._keys[pos] == keys) if len(self._keys) else np.zeros(keys.shape, bool)

    # ---- reads ------------------------------------------------------------------------------
    def _trajectory_starts(self) -> np.ndarray | None:
        """Row of each trajectory's first key, indexed by trajectory id (None if ids are too sparse).

        Datasets number frames 0..n-1 inside each episode, so row = start[trajectory] + base index
        nearly always; a direct offset beats a binary search over all keys, whose scattered
        probes evict the cache lines the feature gather needs next.
        """
        if self._starts is None:
            traj = self._keys >> 32
            top = int(traj[-1]) + 1 if len(traj) else 0
            if top > 4 * len(traj) + 1024:
                self._starts = np.zeros(0, np.int64)
            else:
                self._starts = np.searchsorted(self._keys, np.arange(top, dtype=np.int64) << 32)
        return self._starts if len(self._starts) else None

    def rows(self, trajectory_ids, base_indices) -> np.ndarray:
        """Row numbers of the given keys; ThawError naming the first key that is not cached."""
        keys = pack_keys(trajectory_ids, base_indices)
        n = len(self._keys)
        if n == 0:
            pos = np.zeros(keys.shape, np.int64)
            missing = np.ones(keys.shape, bool)
        else:
            starts = self._trajectory_starts()
            if starts is not None:
                traj = keys >> 32
                pos = starts[np.minimum(traj, len(starts) - 1)] + (keys & 0xFFFFFFFF)
                np.minimum(pos, n - 1, out=pos)
                missing = self._keys[pos] != keys
                if missing.any():  # a key not at its offset (gaps in base indices): search for it
                    pos[missing] = np.minimum(np.searchsorted(self._keys, keys[missing]), n - 1)
                    missing = self._keys[pos] != keys
            else:
                pos = np.minimum(np.searchsorted(self._keys, keys), n - 1)
                missing = self._keys[pos] != keys
        if missing.any():
            t, b = unpack_key(keys[np.argmax(missing)])
            raise ThawError(
                f"feature cache {self.path} has no row for trajectory {t}, base index {b} "
                f"({int(missing.sum())} of {keys.size} requested keys missing); rebuild the cache for this dataset"
            )
        return pos

    def lookup(self, trajectory_ids, base_indices, dtype=None) -> np.ndarray:
        """Features [B, V, D_t] for B keys, in the cache's dtype unless `dtype` is given."""
        out = np.asarray(self.features[self.rows(trajectory_ids, base_indices)])
        return out if dtype is None else out.astype(dtype, copy=False)

    def verify(self) -> None:
        """Full check: re-hash the data files against meta.json (reads every byte)."""
        from harness.cache.format import sha256_file

        for name, key in ((FEATURES, "features_sha256"), (INDEX, "index_sha256")):
            if sha256_file(self.path / name) != self.meta[key]:
                raise CacheFormatError(f"{self.path / name} does not match its checksum: the cache is corrupted")


def _norm(value):
    # JSON turns tuples into lists; compare configs given as tuples against stored lists
    if isinstance(value, tuple | list):
        return [_norm(v) for v in value]
    return value
