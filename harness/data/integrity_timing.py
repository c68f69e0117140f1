"""`thaw bench integrity`: what verifying files against their digests costs (harness.integrity).

Three figures, each measured on files this benchmark writes itself:
- sha256 throughput on one large file (page cache warm: the cost of hashing, not of the disk),
  one thread and several (hashlib releases the GIL while hashing);
- a LeRobot v3 dataset opened with its data files verified, against the same open with them
  already verified by this process (the reads alone): the share verification adds to a start;
- every episode's frames decoded from its videos, against the hashing of those video files
  (each is verified once, when first opened): the share verification adds to reading the data;
- the same episodes with their images inside the parquet, opened verified (only the pieces a start
  reads: state and action) and already verified, beside what hashing those files whole would cost.
Both shares are ratios of hashing to reading the same bytes, so they carry over to a dataset of
any size; `at paper size` multiplies the throughput by the paper's datasets' step counts.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from harness import integrity

# the paper's training sets (Sec. IV): LIBERO ~273k steps x 2 views, RoboCasa-GR1 6.02M steps x 1 view
PAPER = {"LIBERO": (273_000, 2), "RoboCasa-GR1": (6_020_000, 1)}
# bytes per 256x256 h264 frame: an upper round figure for what LeRobot's public camera videos hold
# (lossy yuv420p at crf ~18-30), for the paper-size lines beside the size measured here
PUBLIC_FRAME_BYTES = 10_000


def _frames(rng, n: int, size: int) -> np.ndarray:
    """Camera-like frames: a smooth scene drifting over time plus sensor noise (h264 compresses them
    about as it compresses rendered ones; pure noise would not compress at all)."""
    y, x = np.mgrid[0:size, 0:size] / size
    t = np.arange(n)[:, None, None] / max(n, 1)
    base = np.stack([np.sin(6 * x + 3 * t), np.cos(5 * y - 2 * t), np.sin(4 * (x + y) + t)], axis=-1)
    noise = rng.normal(0, 0.04, (n, size, size, 3))
    return np.clip((base * 0.5 + 0.5 + noise) * 255, 0, 255).astype(np.uint8)


def _best(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _image_in_parquet(root: Path, rng, episodes: int, frames: int, size: int) -> str:
    """The same episodes with their frames as PNG inside the parquet (LeRobot's `image` features):
    a start reads only the state/action columns, so only the pieces holding them are hashed."""
    from harness.data.episode import Episode
    from harness.data.lerobot_read import LeRobotDataset
    from harness.data.lerobot_write import write_lerobot_v3

    eps = (Episode(f"task {i % 4}", rng.normal(size=(frames, 9)).astype(np.float32),
                   rng.uniform(-1, 1, (frames, 7)).astype(np.float32),
                   {v: _frames(rng, frames, size) for v in ("agentview", "wrist")}) for i in range(episodes))
    ds_root = root / "dataset-images"
    write_lerobot_v3(ds_root, eps, fps=20, storage="image")
    files = integrity.read_manifest(ds_root)["files"]
    data = [ds_root / k for k in files if k.startswith("data/")]
    data_bytes = sum(files[k]["size"] for k in files if k.startswith("data/"))

    def open_cold():
        integrity.forget()
        before = integrity.hashed["bytes"]
        LeRobotDataset(ds_root)
        return integrity.hashed["bytes"] - before

    read = open_cold()
    cold = _best(open_cold)
    warm = _best(lambda: LeRobotDataset(ds_root))
    whole = _best(lambda: [integrity.file_digest(p) for p in data])
    return (f"images in parquet ({episodes} episodes, {data_bytes / 1e6:.1f} MB of frame files with their PNGs): open "
            f"{cold * 1e3:.1f} ms verified ({read / 1e6:.2f} MB hashed, the pieces holding state and action), "
            f"{warm * 1e3:.1f} ms already verified: verification adds {100 * (cold - warm) / warm:.1f}% to the open; "
            f"hashing the whole files at open would take {whole * 1e3:.1f} ms ({100 * whole / warm:.0f}% of it)")


def integrity_costs(mb: int = 256, episodes: int = 40, frames: int = 120, size: int = 128,
                    folder: str | None = None) -> list[str]:
    from harness.data.episode import Episode
    from harness.data.lerobot_read import LeRobotDataset
    from harness.data.lerobot_write import write_lerobot_v3

    root = Path(tempfile.mkdtemp(prefix="thaw-integrity-", dir=folder))
    lines = []
    try:
        blob = root / "blob.bin"
        blob.write_bytes(os.urandom(mb << 20))
        one = _best(lambda: integrity.file_digest(blob))
        parts = [root / f"part{i}.bin" for i in range(8)]
        for p in parts:
            p.write_bytes(os.urandom((mb << 20) // 8))
        integrity.record(root, parts)
        threads = min(8, os.cpu_count() or 1)

        def many():
            integrity.forget()
            integrity.verify_many(parts, root, threads=threads)

        par = _best(many)
        gbs, gbs_par = mb / 1024 / one, mb / 1024 / par
        lines.append(f"sha256: {gbs:.2f} GB/s on one thread, {gbs_par:.2f} GB/s on {threads} threads "
                     f"({mb} MB, page cache warm)")

        rng = np.random.default_rng(0)
        eps = [Episode(f"task {i % 4}", rng.normal(size=(frames, 9)).astype(np.float32),
                       rng.uniform(-1, 1, (frames, 7)).astype(np.float32),
                       {v: _frames(rng, frames, size) for v in ("agentview", "wrist")}) for i in range(episodes)]
        ds_root = root / "dataset"
        write_lerobot_v3(ds_root, eps, fps=20, codec="h264", data_file_mb=1.0, video_file_mb=2.0)
        del eps
        files = integrity.read_manifest(ds_root)["files"]
        data_bytes = sum(e["size"] for k, e in files.items() if k.startswith("data/"))
        video_bytes = sum(e["size"] for k, e in files.items() if k.startswith("videos/"))

        def open_cold():
            integrity.forget()
            return LeRobotDataset(ds_root)

        cold = _best(open_cold)
        LeRobotDataset(ds_root)
        warm = _best(lambda: LeRobotDataset(ds_root))
        n_frames = episodes * frames
        lines.append(f"dataset open ({episodes} episodes, {n_frames} frames, {data_bytes / 1e6:.1f} MB of frame "
                     f"files): {cold * 1e3:.1f} ms verified, {warm * 1e3:.1f} ms already verified: verification adds "
                     f"{100 * (cold - warm) / warm:.1f}% to the open")

        ds = LeRobotDataset(ds_root)
        cams = list(ds.cameras.values())

        def decode_all():
            ds._cache.clear()
            for e in range(len(ds)):
                for c in cams:
                    ds.frames(e, c)

        decode = _best(decode_all, 1)
        videos = [ds_root / k for k in files if k.startswith("videos/")]
        hashing = _best(lambda: [integrity.file_digest(p) for p in videos])
        lines.append(f"videos ({len(videos)} files, {video_bytes / 1e6:.1f} MB, {video_bytes / n_frames / len(cams):.0f} "
                     f"bytes per frame and view): decoding every frame {decode:.2f} s, hashing every file {hashing * 1e3:.1f} ms: "
                     f"verification adds {100 * hashing / decode:.2f}% to one pass over the data")

        lines.append(_image_in_parquet(root, rng, episodes, frames, size))

        def repeat_verify():
            for _ in range(10_000):
                integrity.verify(videos[0], ds_root, "video")

        per_call = _best(repeat_verify) / 10_000
        lines.append(f"a file already verified by this process: {per_call * 1e6:.1f} us per open (no hashing)")
        measured = video_bytes / n_frames / len(cams)
        for name, (steps, views) in PAPER.items():
            for per_frame, how in ((measured, "as these frames"), (PUBLIC_FRAME_BYTES, "public h264 datasets' order")):
                total = steps * views * per_frame
                lines.append(f"at paper size, {name} ({steps:,} steps x {views} view(s) at {per_frame:,.0f} B/frame, "
                             f"{how}: {total / 1e9:.1f} GB of video): {total / 1e9 / gbs:.1f} s to hash on one thread, "
                             f"{total / 1e9 / gbs_par:.1f} s on {threads}, once per process as each file is first read")
    finally:
        shutil.rmtree(root, ignore_errors=True)
        integrity.forget()
    return lines
