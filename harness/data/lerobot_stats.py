"""Per-episode and dataset statistics of every feature, in the keys and shapes LeRobot's tools read.

LeRobot's trainer normalises cameras with `meta/stats.json` (every feature, cameras included), and
its dataset tools (`lerobot-edit-dataset`) rebuild stats.json from the per-episode
`stats/<feature>/<stat>` columns of `meta/episodes`. What LeRobot 0.4 computes, and so this module:

- every non-string feature: min, max, mean, std, count, and the quantiles q01 q10 q50 q90 q99;
- vectors (state, action) per dimension, shape (D,); scalar columns (timestamp, frame_index,
  episode_index, index, task_index) shape (1,); count is always [frames];
- cameras from sampled frames: max(min(100, T), min(int(T**0.75), 10000)) frames at evenly spaced
  indices (rounded linspace over the episode), every k-th pixel when a side is 300 px or more
  (k = int(longer side / 150)), per channel over all sampled pixels, divided by 255, shape (3,1,1);
  count = the number of sampled frames;
- quantiles from a 5000-bin histogram over [min - 1e-10, max + 1e-10], interpolated linearly
  within the bin; fewer than two values give quantiles equal to the mean;
- the dataset's stats: episodes combined by count (weighted means, pooled variance, quantiles
  weighted by count, min of mins, max of maxes, summed counts).

One difference on purpose: the std of camera pixels is computed in float64. LeRobot 0.4.4 squares
the uint8 pixels before averaging (the square wraps at 256), which gives a camera std of 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
BINS = 5000
SCALAR_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def sample_indices(n: int) -> np.ndarray:
    """Which of an episode's `n` frames a camera's statistics read (LeRobot's rule)."""
    count = max(min(100, n), min(int(n**0.75), 10_000))
    return np.round(np.linspace(0, n - 1, count)).astype(int)


def _quantiles(col: np.ndarray, lo: float, hi: float) -> list[float]:
    """QUANTILES of one column from its histogram (LeRobot's estimate, not the exact order statistic)."""
    edges = np.linspace(lo - 1e-10, hi + 1e-10, BINS + 1)
    cum = np.cumsum(np.histogram(col, bins=edges)[0])
    out = []
    for q in QUANTILES.values():
        target = q * len(col)
        i = int(np.searchsorted(cum, target))
        if i == 0:
            out.append(float(edges[0]))
        elif i >= len(cum):
            out.append(float(edges[-1]))
        elif cum[i] == cum[i - 1]:
            out.append(float(edges[i]))
        else:
            frac = (target - cum[i - 1]) / (cum[i] - cum[i - 1])
            out.append(float(edges[i] + frac * (edges[i + 1] - edges[i])))
    return out


def _columns_stats(x: np.ndarray, count: int) -> dict[str, np.ndarray]:
    """Stats of the columns of `x` (N, D), float64; `count` is what the count field says."""
    x = np.asarray(x, dtype=np.float64)
    mean = x.mean(0)
    out = {"min": x.min(0), "max": x.max(0), "mean": mean, "std": x.std(0), "count": np.array([count])}
    if len(x) < 2:
        out.update({key: mean.copy() for key in QUANTILES})
        return out
    per_dim = np.array([_quantiles(x[:, d], out["min"][d], out["max"][d]) for d in range(x.shape[1])])
    out.update({key: per_dim[:, i] for i, key in enumerate(QUANTILES)})
    return out


def vector_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """(T, D) -> per-dimension stats, shape (D,); (T,) -> shape (1,)."""
    x = np.asarray(x)
    return _columns_stats(x.reshape(len(x), -1), len(x))


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """(T, H, W, 3) uint8 frames of one episode -> per-channel stats in [0, 1], shape (3, 1, 1)."""
    sampled = frames[sample_indices(len(frames))]
    h, w = sampled.shape[1:3]
    if max(h, w) >= 300:
        k = int(max(h, w) / 150)
        sampled = sampled[:, ::k, ::k]
    out = _columns_stats(sampled.reshape(-1, sampled.shape[-1]), len(sampled))
    return {k: v if k == "count" else (v / 255.0).reshape(-1, 1, 1) for k, v in out.items()}


def episode_stats(columns: dict[str, np.ndarray], cameras: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """One episode: `columns` (feature -> (T,) or (T, D) values), `cameras` (feature -> frames)."""
    out = {key: vector_stats(v) for key, v in columns.items()}
    out.update({key: image_stats(v) for key, v in cameras.items()})
    return out


def aggregate(episodes: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """The dataset's stats from its episodes' (LeRobot's combination by count)."""
    out = {}
    for key in episodes[0]:
        parts = [e[key] for e in episodes if key in e]
        counts = np.array([float(p["count"][0]) for p in parts])
        total = counts.sum()
        shape = (-1,) + (1,) * parts[0]["mean"].ndim
        w = counts.reshape(shape)
        means = np.stack([p["mean"] for p in parts])
        mean = (means * w).sum(0) / total
        var = ((np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2) * w).sum(0) / total
        agg = {"min": np.stack([p["min"] for p in parts]).min(0), "max": np.stack([p["max"] for p in parts]).max(0),
               "mean": mean, "std": np.sqrt(var), "count": np.array([int(total)])}
        for q in QUANTILES:
            agg[q] = (np.stack([p[q] for p in parts]) * w).sum(0) / total
        out[key] = agg
    return out


def to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {key: {k: np.asarray(v).tolist() for k, v in s.items()} for key, s in stats.items()}


def episode_columns(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """One meta/episodes row's `stats/<feature>/<stat>` columns (nested lists, as LeRobot stores them)."""
    return {f"stats/{key}/{k}": np.asarray(v).tolist() for key, s in stats.items() for k, v in s.items()}
