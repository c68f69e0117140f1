"""The feature cache: format, lookup by key, fingerprint checks, truncation, shards and resume."""

import pickle

import numpy as np
import pytest

from harness.cache import ChunkedCacheWriter, FeatureCache, merge_caches, write_cache
from harness.errors import ThawError

FP = {"dataset": "synthetic", "dataset_version": "1", "teacher": "toy", "layer": 3, "views": ["agentview", "wrist"],
      "teacher_dim": 8, "dtype": "float16", "code_version": "test"}


def _data(n=500, V=2, D=8, seed=0):
    rng = np.random.default_rng(seed)
    keys = np.stack([np.repeat(np.arange(n // 10), 10), np.tile(np.arange(10), n // 10)], 1)
    keys = keys[rng.permutation(n)]  # written unsorted on purpose
    return keys, rng.standard_normal((n, V, D)).astype(np.float32)


def test_roundtrip_and_random_lookup(tmp_path):
    keys, feats = _data(n=2000)
    write_cache(tmp_path / "c", keys, feats, FP)
    cache = FeatureCache.open(tmp_path / "c")
    assert (len(cache), cache.teacher_dim, cache.views) == (2000, 8, ("agentview", "wrist"))
    assert cache.fingerprint == FP and cache.dtype == np.float16
    rng = np.random.default_rng(1)
    pick = rng.integers(0, 2000, 100_000)  # 10^5 random keys, with repeats
    got = cache.lookup(keys[pick, 0], keys[pick, 1])
    assert got.shape == (100_000, 2, 8) and got.dtype == np.float16
    np.testing.assert_array_equal(got, feats[pick].astype(np.float16))
    assert cache.lookup(keys[:3, 0], keys[:3, 1], dtype=np.float32).dtype == np.float32


def test_fingerprint_mismatch_names_the_field(tmp_path):
    keys, feats = _data()
    write_cache(tmp_path / "c", keys, feats, FP)
    cache = FeatureCache.open(tmp_path / "c")
    cache.check({"teacher": "toy", "layer": 3, "views": ("agentview", "wrist")})  # tuples match stored lists
    with pytest.raises(ThawError, match=r"layer=3.*asks for layer=24"):
        cache.check({"teacher": "toy", "layer": 24, "dataset": "other"})
    with pytest.raises(ThawError, match="dataset='synthetic'"):
        cache.check({"dataset": "libero"})
    with pytest.raises(ThawError, match="no field 'seed'"):
        cache.check({"seed": 0})


def test_missing_key_names_trajectory_and_index(tmp_path):
    keys, feats = _data()
    write_cache(tmp_path / "c", keys, feats, FP)
    cache = FeatureCache.open(tmp_path / "c")
    with pytest.raises(ThawError, match="trajectory 7, base index 99"):
        cache.lookup([0, 7], [0, 99])
    assert cache.contains([0, 7], [0, 99]).tolist() == [True, False]


@pytest.mark.parametrize("victim", ["features.bin", "index.npy"])
def test_truncated_file_is_detected(tmp_path, victim):
    keys, feats = _data()
    write_cache(tmp_path / "c", keys, feats, FP)
    path = tmp_path / "c" / victim
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(ThawError, match="truncated"):
        FeatureCache.open(tmp_path / "c")


def test_corruption_is_found_by_verify_and_missing_meta_refused(tmp_path):
    keys, feats = _data()
    write_cache(tmp_path / "c", keys, feats, FP)
    FeatureCache.open(tmp_path / "c").verify()
    path = tmp_path / "c" / "features.bin"
    raw = bytearray(path.read_bytes())
    raw[100] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ThawError, match="checksum"):
        FeatureCache.open(tmp_path / "c").verify()
    (tmp_path / "c" / "meta.json").unlink()
    with pytest.raises(ThawError, match="not a finished feature cache"):
        FeatureCache.open(tmp_path / "c")


def test_duplicate_keys_refused(tmp_path):
    keys, feats = _data()
    keys[5] = keys[6]
    with pytest.raises(ThawError, match="appears twice"):
        write_cache(tmp_path / "c", keys, feats, FP)
    assert not (tmp_path / "c").exists() and not list(tmp_path.iterdir())  # no half-written folder left


def test_two_shards_merged_equal_one_pass(tmp_path):
    keys, feats = _data(n=1000)
    write_cache(tmp_path / "one", keys, feats, FP)
    write_cache(tmp_path / "s0", keys[:400], feats[:400], FP)
    write_cache(tmp_path / "s1", keys[400:], feats[400:], FP)
    merge_caches([tmp_path / "s1", tmp_path / "s0"], tmp_path / "merged")
    for name in ("features.bin", "index.npy", "meta.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "merged" / name).read_bytes()
    write_cache(tmp_path / "other", keys[:10], feats[:10], {**FP, "layer": 4})
    with pytest.raises(ThawError, match="layer"):
        merge_caches([tmp_path / "s0", tmp_path / "other"], tmp_path / "bad")
    with pytest.raises(ThawError, match="more than one shard"):
        merge_caches([tmp_path / "s0", tmp_path / "one"], tmp_path / "bad")


def test_chunked_writer_resumes_and_refuses_another_spec(tmp_path):
    keys, feats = _data(n=100)
    spec = dict(fingerprint=FP, views=FP["views"], teacher_dim=8, positions=(0, 100))
    w = ChunkedCacheWriter.open(tmp_path / "b", **spec)
    for start, stop in w.pending(32)[:2]:  # "killed" after two chunks
        w.write_chunk(start, keys[start:stop], feats[start:stop])
    with pytest.raises(ThawError, match="incomplete"):
        w.finalize()
    with pytest.raises(ThawError, match="fingerprint.layer"):
        ChunkedCacheWriter.open(tmp_path / "b", **{**spec, "fingerprint": {**FP, "layer": 9}})
    w = ChunkedCacheWriter.open(tmp_path / "b", **spec)
    assert w.pending(32) == [(64, 96), (96, 100)]
    for start, stop in w.pending(32):
        w.write_chunk(start, keys[start:stop], feats[start:stop])
    w.finalize()
    write_cache(tmp_path / "ref", keys, feats, FP)
    for name in ("features.bin", "index.npy", "meta.json"):
        assert (tmp_path / "b" / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["features.bin", "index.npy", "meta.json"]


def test_cache_pickles_for_dataloader_workers(tmp_path):
    keys, feats = _data()
    write_cache(tmp_path / "c", keys, feats, FP)
    cache = FeatureCache.open(tmp_path / "c")
    cache.lookup(keys[:2, 0], keys[:2, 1])  # memmap opened
    clone = pickle.loads(pickle.dumps(cache))
    np.testing.assert_array_equal(clone.lookup(keys[:5, 0], keys[:5, 1]), cache.lookup(keys[:5, 0], keys[:5, 1]))


def test_lookup_with_gaps_in_base_indices_and_sparse_trajectories(tmp_path):
    """Keys off the per-trajectory offset (frame gaps, huge ids) still find their rows."""
    for name, last in (("dense", 9), ("sparse", 2**30)):  # offsets table / binary-search fallback
        keys = np.array([[0, 0], [0, 2], [0, 5], [3, 1], [3, 2], [7, 0], [last, 4]], dtype=np.int64)
        feats = np.arange(len(keys) * 2 * 3, dtype=np.float32).reshape(len(keys), 2, 3)
        cache = FeatureCache.open(write_cache(tmp_path / name, keys, feats, {"views": ["a", "b"]}, dtype="float32"))
        order = np.array([6, 2, 0, 4, 5, 1, 3])
        assert np.array_equal(cache.lookup(keys[order, 0], keys[order, 1]), feats[order]), name
        with pytest.raises(ThawError, match="no row for trajectory 0, base index 1"):
            cache.lookup([0], [1])
        with pytest.raises(ThawError, match="no row for trajectory 0, base index 1"):
            cache.rows([0, 0], [2, 1])
        assert np.array_equal(cache.rows(keys[order, 0], keys[order, 1]), order)
        with pytest.raises(ThawError, match="no row for trajectory 5, base index 0"):
            cache.lookup([5], [0])
        with pytest.raises(ThawError, match="no row for trajectory 12, base index 0"):
            cache.lookup([12], [0])
        with pytest.raises(ThawError, match="no row for trajectory 3, base index 9"):  # past a row's width
            cache.lookup([3, 3], [2, 9])
        with pytest.raises(ThawError, match=r"trajectory ids must be in \[0, 2\^31\)"):  # not wrapped to a row
            cache.lookup([-1], [0])
        strided = np.stack([keys[order, 0], keys[order, 1]], axis=1)  # column views, as a batch slices them
        assert np.array_equal(cache.lookup(strided[:, 0], strided[:, 1]), feats[order]), name
