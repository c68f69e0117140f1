"""Camera frames as mp4 through PyAV.

The default codec, libx264rgb at crf 0, is lossless H.264 in RGB: frames read back bit-exact,
so a generated dataset round-trips. `h264` (yuv420p, lossy) matches what most public LeRobot
datasets use and is smaller.
"""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np

CODECS = {
    # zerolatency: no lookahead, so packets (and the size a writer rotates files by) follow
    # the frames at once; lossless either way
    "libx264rgb": ("libx264rgb", "rgb24", {"crf": "0", "preset": "veryfast", "tune": "zerolatency"}),
    "h264": ("libx264", "yuv420p", {"crf": "18", "preset": "veryfast"}),
}


class VideoWriter:
    """Appends frames to one mp4; several episodes may share a file (LeRobot v3.0)."""

    def __init__(self, path: Path, fps: int, height: int, width: int, codec: str = "libx264rgb"):
        name, pix_fmt, options = CODECS[codec]
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(self.path), "w", format="mp4")
        self.stream = self.container.add_stream(name, rate=fps)
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, pix_fmt
        self.stream.options = dict(options)
        # a keyframe every 2 s bounds how far a reader decodes after seeking to an episode
        self.stream.codec_context.gop_size = 2 * fps
        self.frames = 0
        self.bytes = 0  # encoded so far: what the writer rotates files by

    def _mux(self, packets) -> None:
        for packet in packets:
            self.bytes += packet.size
            self.container.mux(packet)

    def write(self, frames: np.ndarray) -> None:
        for frame in frames:
            self._mux(self.stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")))
            self.frames += 1

    def close(self) -> None:
        self._mux(self.stream.encode())
        self.container.close()


def read_video(path: str | Path, start_s: float = 0.0, end_s: float | None = None, fps: float | None = None) -> np.ndarray:
    """Frames with timestamp in [start_s, end_s), uint8 [N, H, W, 3], in presentation order.

    LeRobot v3.0 keeps many episodes in one file: an episode is the [from, to) timestamp
    window of its row in meta/episodes. Half a frame period of tolerance absorbs rounding.
    """
    try:
        return _read_video(path, start_s, end_s, fps)
    except (FileNotFoundError, av.error.FFmpegError) as exc:  # missing, truncated or not a video
        from harness.errors import ThawError

        raise ThawError(f"video '{path}' cannot be decoded ({exc.strerror or exc}); the dataset is incomplete or "
                        "damaged: copy it again or regenerate it") from None


def _read_video(path, start_s, end_s, fps) -> np.ndarray:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        eps = 0.5 / (fps or float(stream.average_rate or 30))
        if start_s > 0:
            container.seek(int(max(start_s - eps, 0) / stream.time_base), stream=stream, backward=True)
        frames = []
        for frame in container.decode(stream):
            t = float(frame.pts * stream.time_base)
            if t < start_s - eps:
                continue
            if end_s is not None and t >= end_s - eps:
                break
            frames.append(frame.to_ndarray(format="rgb24"))
    if not frames:
        raise ValueError(f"video {path} has no frames in [{start_s}, {end_s})")
    return np.stack(frames)
