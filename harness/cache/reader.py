"""`FeatureCache`: the training-side view of a cache folder (see `harness.cache.format`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.cache.format import (
    DTYPES,
    FEATURES,
    INDEX,
    MAX_INDEX,
    CacheFormatError,
    pack_keys,
    read_meta,
    unpack_key,
)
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
        self._rows_array: np.ndarray | None = None  # `features` as a plain array (no memmap subclass per read)
        self._table: tuple[np.ndarray, tuple[int, int]] | None = None  # row of each key, built on first read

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
        state["_features"] = state["_rows_array"] = None  # memmaps are re-opened per process
        state["_table"] = None  # and the row table rebuilt there (no need to pickle it)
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
    def _row_table(self) -> tuple[np.ndarray, tuple[int, int]]:
        """Row of every (trajectory, base index) as a flat [trajectories x width] table and its shape;
        an empty table where keys are too sparse for one. A slot without a key holds `len(self)`,
        one past the last row, so gathering features at it fails like any out-of-range index.

        Datasets number frames 0..n-1 inside each episode, so the table is about as long as the
        cache: a key's row is one bounds-checked ravel and one gather, instead of packing keys and
        a binary search over all of them (whose scattered probes also evict the cache lines the
        feature gather needs next).
        """
        if self._table is None:
            n = len(self._keys)
            traj, base = self._keys >> 32, self._keys & MAX_INDEX
            shape = (int(traj[-1]) + 1, int(base.max()) + 1) if n else (0, 0)
            if shape[0] * shape[1] > 4 * n + 1024:
                self._table = (np.zeros(0, np.int64), (0, 0))
            else:
                table = np.full(shape[0] * shape[1], n, np.int64)
                table[traj * shape[1] + base] = np.arange(n, dtype=np.int64)
                self._table = (table, shape)
        return self._table

    def _table_rows(self, t: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """Rows from the table (`len(self)` where a key has none), or None for a key outside it."""
        table, shape = self._row_table()
        if not len(table) or t.shape != b.shape:
            return None
        try:  # ravel_multi_index bounds-checks both columns in one pass (negative ids included)
            return table[np.ravel_multi_index((t, b), shape)]
        except ValueError:
            return None

    def rows(self, trajectory_ids, base_indices) -> np.ndarray:
        """Row numbers of the given keys; ThawError naming the first key that is not cached."""
        t = np.asarray(trajectory_ids, dtype=np.int64).reshape(-1)
        b = np.asarray(base_indices, dtype=np.int64).reshape(-1)
        pos = self._table_rows(t, b)
        if pos is not None and (not pos.size or pos.max() < len(self._keys)):
            return pos
        return self._search_rows(t, b)  # a key outside the table, a missing key, or a sparse cache

    def _search_rows(self, trajectory_ids, base_indices) -> np.ndarray:
        """`rows` by binary search over the sorted keys (checks every key, names a missing one)."""
        keys = pack_keys(trajectory_ids, base_indices)
        n = len(self._keys)
        if n == 0:
            pos = np.zeros(keys.shape, np.int64)
            missing = np.ones(keys.shape, bool)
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
        if self._rows_array is None:
            self._rows_array = self.features.view(np.ndarray)
        t = np.asarray(trajectory_ids, dtype=np.int64).reshape(-1)
        b = np.asarray(base_indices, dtype=np.int64).reshape(-1)
        pos = self._table_rows(t, b)
        try:  # a key without a row points one past the end: the gather's own bounds check finds it
            out = None if pos is None else self._rows_array[pos]
        except IndexError:
            out = None
        if out is None:
            out = self._rows_array[self._search_rows(t, b)]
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
