"""Cache read throughput: `FeatureCache.lookup` by key vs indexing a raw `numpy.memmap` by row.

Both read the same random rows in the same batches from the same file (page cache warm for both,
read once untimed first), so the ratio is the cost of the key index.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from harness.cache.format import FEATURES
from harness.cache.reader import FeatureCache
from harness.cache.writer import write_cache


def read_throughput(rows: int = 200_000, views: int = 2, dim: int = 1024, batch_size: int = 256,
                    lookups: int = 100_000, folder: str | None = None, seed: int = 0) -> str:
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        path = Path(tmp) / "cache"
        per_traj = 200
        keys = np.stack([np.arange(rows) // per_traj, np.arange(rows) % per_traj], 1)
        feats = rng.standard_normal((rows, views, dim), dtype=np.float32).astype(np.float16)
        write_cache(path, keys, feats, {"bench": True})
        del feats
        cache = FeatureCache.open(path)
        raw = np.memmap(path / FEATURES, dtype=np.float16, mode="r", shape=(rows, views, dim))
        pick = rng.integers(0, rows, lookups)
        batches = [pick[i:i + batch_size] for i in range(0, lookups, batch_size)]
        tids, bidx = keys[:, 0], keys[:, 1]
        key_batches = [(tids[b], bidx[b]) for b in batches]  # the training batch carries these already
        np.asarray(raw[np.sort(pick)]).sum()  # warm the page cache for both readers

        def run_raw():
            for b in batches:
                raw[b]

        def run_cache():
            for t, i in key_batches:
                cache.lookup(t, i)

        best = {}
        for name, fn in (("raw", run_raw), ("cache", run_cache)) * 3:
            t = time.perf_counter()
            fn()
            best[name] = min(best.get(name, np.inf), time.perf_counter() - t)
        ok = np.array_equal(cache.lookup(tids[batches[0]], bidx[batches[0]]), raw[batches[0]])
    r_raw, r_cache = lookups / best["raw"], lookups / best["cache"]
    mib = rows * views * dim * 2 / 2**20
    return (f"cache read, {rows} rows x {views} views x {dim} float16 ({mib:.0f} MiB), {lookups} random keys "
            f"in batches of {batch_size}: FeatureCache.lookup {r_cache:,.0f} rows/s, raw numpy.memmap "
            f"{r_raw:,.0f} rows/s, ratio {r_cache / r_raw:.2f}x (target >= 0.9x); rows identical: {ok}")
