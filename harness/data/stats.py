"""Normalisation statistics for state and action, and the normaliser that applies them.

Stats follow LeRobot's meta/stats.json: per feature key, per dimension, mean/std/min/max
plus the 1st and 99th percentiles (q01/q99, what StarVLA/GR00T normalise actions with).
"""

from __future__ import annotations

import numpy as np

MODES = ("none", "mean_std", "min_max", "q01_q99")


def compute_stats(x: np.ndarray) -> dict[str, list[float]]:
    x = np.asarray(x, dtype=np.float64)
    return {
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "q01": np.quantile(x, 0.01, axis=0).tolist(),
        "q99": np.quantile(x, 0.99, axis=0).tolist(),
        "count": [int(len(x))],
    }


class Normalizer:
    """x -> normalised and back. min_max and q01_q99 map the range to [-1, 1] (q01_q99 clips);
    a dimension with (near) zero spread is only centred (maps to 0) instead of divided by ~0.

    Two options carry StarVLA's (and GR00T's) rule for the statistics it ships: `stats["mask"]`
    (one bool per dimension; False passes the dimension through unchanged both ways, as StarVLA
    leaves its gripper channel) and `clip` (un-normalising clips the value to [-1, 1] first, so an
    action never leaves the statistics' range; a zero-spread dimension maps back to its constant)."""

    def __init__(self, stats: dict[str, list[float]], mode: str, clip: bool = False):
        if mode not in MODES:
            raise ValueError(f"normalisation mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.clip = clip
        self.mask = None if stats.get("mask") is None else np.asarray(stats["mask"], dtype=bool)
        if mode == "mean_std":
            self.center, scale = np.asarray(stats["mean"]), np.asarray(stats["std"])
        elif mode in ("min_max", "q01_q99"):
            lo, hi = (stats["min"], stats["max"]) if mode == "min_max" else (stats["q01"], stats["q99"])
            lo, hi = np.asarray(lo), np.asarray(hi)
            self.center, scale = (hi + lo) / 2, (hi - lo) / 2
        else:
            self.center, scale = np.zeros(1), np.ones(1)
        self.flat = scale < 1e-8
        self.scale = np.where(self.flat, 1.0, scale)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        if self.mode == "none":
            return np.asarray(x, dtype=np.float32)
        x = np.asarray(x, dtype=np.float64)
        y = (x - self.center) / self.scale
        if self.mode == "q01_q99":
            y = np.clip(y, -1.0, 1.0)
        if self.mask is not None:
            y = np.where(self.mask, y, x)
        return y.astype(np.float32)

    def unnormalize(self, y: np.ndarray) -> np.ndarray:
        if self.mode == "none":
            return np.asarray(y, dtype=np.float32)
        y = np.asarray(y, dtype=np.float64)
        if self.clip:
            y = np.clip(y, -1.0, 1.0)
        x = y * self.scale + self.center
        if self.clip:
            x = np.where(self.flat, self.center, x)
        if self.mask is not None:
            x = np.where(self.mask, x, y)
        return x.astype(np.float32)
