"""The offline teacher-feature cache: read by key at training time, written once by `thaw cache build`.

    cache = FeatureCache.open(path)
    cache.check({"teacher": "cosmos3-nano", "layer": 24, ...})
    feats = cache.lookup(trajectory_ids, base_indices)      # [B, V, D_t]

This package never imports teacher code: training reads the cache and nothing else.
"""

from harness.cache.format import FORMAT_VERSION, CacheFormatError
from harness.cache.reader import FeatureCache
from harness.cache.writer import ChunkedCacheWriter, merge_caches, write_cache

__all__ = ["FORMAT_VERSION", "CacheFormatError", "ChunkedCacheWriter", "FeatureCache", "merge_caches", "write_cache"]
