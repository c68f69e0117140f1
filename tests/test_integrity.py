"""harness.integrity: digests recorded by writers, checked once per file by readers."""

import pytest

from harness import integrity


def test_record_verify_once_and_refuse_a_change(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "sub" / "b.bin"
    b.parent.mkdir()
    a.write_bytes(b"x" * 1000)
    b.write_bytes(b"y" * 10)
    integrity.record(tmp_path, [a, b], episodes=3)
    m = integrity.read_manifest(tmp_path)
    assert set(m["files"]) == {"a.bin", "sub/b.bin"} and m["episodes"] == 3 and m["source"] == "thaw"
    before = integrity.hashed["files"]
    for _ in range(3):
        integrity.verify(a, tmp_path)
        integrity.verify(b)  # the nearest manifest above that lists it
    assert integrity.hashed["files"] - before == 2  # once per file while it is unchanged
    a.write_bytes(b"x" * 999 + b"z")  # same size, one byte different
    with pytest.raises(integrity.IntegrityError, match=r"a\.bin' does not match the digest") as err:
        integrity.verify(a, tmp_path, "weights")
    assert str(err.value).startswith("weights '") and "\n" not in str(err.value)
    b.unlink()
    with pytest.raises(integrity.IntegrityError, match=r"b\.bin' is missing, though .*digests\.json lists it"):
        integrity.verify(b)
    (tmp_path / "unlisted").write_bytes(b"?")
    integrity.verify(tmp_path / "unlisted")  # not recorded: read unverified


def test_verify_many_and_a_damaged_manifest(tmp_path):
    files = [tmp_path / f"f{i}" for i in range(5)]
    for i, f in enumerate(files):
        f.write_bytes(bytes([i]) * 4096)
    integrity.record(tmp_path, files)
    integrity.forget()
    integrity.verify_many(files, tmp_path, threads=3)
    files[3].write_bytes(b"\0" * 4095)
    with pytest.raises(integrity.IntegrityError, match=r"f3' is 4095 bytes, but 4096 were written"):
        integrity.verify_many(files, tmp_path, threads=3)
    integrity.manifest_path(tmp_path).write_text("{not json")
    with pytest.raises(integrity.IntegrityError, match=r"digests\.json' is damaged"):
        integrity.verify(files[0], tmp_path)


def test_the_benchmark_prints_its_figures(tmp_path):
    from harness.data.integrity_timing import integrity_costs

    lines = integrity_costs(mb=4, episodes=2, frames=8, size=32, folder=str(tmp_path))
    assert lines[0].startswith("sha256: ") and any("verification adds" in line for line in lines)
    assert any(line.startswith("at paper size, RoboCasa-GR1") for line in lines)
    assert not list(tmp_path.iterdir())  # its files are removed


def test_a_relative_root_records_its_files_once(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root = tmp_path.relative_to(tmp_path) / "ds"
    (root / "data").mkdir(parents=True)
    (root / "data" / "f.bin").write_bytes(b"z" * 64)
    integrity.record_tree(root)  # as `thaw data generate --out ds` records its dataset
    integrity.record(root, [root / "data" / "f.bin"])
    assert set(integrity.read_manifest(root)["files"]) == {"data/f.bin"}
    integrity.verify(root / "data" / "f.bin", root)


def test_images_in_parquet_are_verified_a_piece_at_a_time(tmp_path):
    """A start hashes only the pieces holding state and action; an episode's images are checked when
    they are first read, and a changed byte among them is refused there, naming the file."""
    import numpy as np

    from harness.data.episode import Episode
    from harness.data.lerobot_read import LeRobotDataset
    from harness.data.lerobot_write import write_lerobot_v3

    rng = np.random.default_rng(0)
    eps = [Episode(f"t{i}", rng.normal(size=(40, 9)).astype(np.float32), rng.uniform(-1, 1, (40, 7)).astype(np.float32),
                   {v: rng.integers(0, 256, (40, 64, 64, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
           for i in range(4)]
    write_lerobot_v3(tmp_path / "ds", eps, fps=20, storage="image")
    files = integrity.read_manifest(tmp_path / "ds")["files"]
    (rel, entry), = [(k, e) for k, e in files.items() if k.startswith("data/")]
    assert len(entry["blocks"]) == -(-entry["size"] // integrity.BLOCK)
    integrity.forget()
    before = integrity.hashed["bytes"]
    ds = LeRobotDataset(tmp_path / "ds")
    assert integrity.hashed["bytes"] - before < entry["size"] / 2  # not the images
    np.testing.assert_array_equal(ds.frames(3, ds.resolve_camera("wrist")), eps[3].images["wrist"])

    path = tmp_path / "ds" / rel
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata.row_group(2)  # episode 2's wrist images, past any piece with scalars
    col = next(meta.column(i) for i in range(meta.num_columns) if "wrist" in meta.column(i).path_in_schema)
    data = bytearray(path.read_bytes())
    data[col.data_page_offset + col.total_compressed_size // 2] ^= 1
    path.write_bytes(bytes(data))
    integrity.forget()
    ds = LeRobotDataset(tmp_path / "ds")  # the state and action pieces are whole
    with pytest.raises(integrity.IntegrityError, match=r"dataset file '.*\.parquet' does not match the digest .*bytes "
                                                       r"\d+\.\.\d+") as err:
        for e in range(len(ds)):
            for cam in ds.cameras.values():
                ds.frames(e, cam)
    assert "\n" not in str(err.value)
    with pytest.raises(integrity.IntegrityError, match=r"does not match the digest"):
        integrity.verify(path)  # and verified whole, it is refused too
