"""Synthetic episodes with known dynamics, for tests and benchmarks without a simulator:
a coloured square moves by the (dx, dy) of each action; the second view sees it mirrored.
"""

from __future__ import annotations

import numpy as np

from harness.teachers.world_model import Transitions


def moving_square_episodes(episodes: int = 8, length: int = 24, size: int = 64, views: int = 2, action_dim: int = 7,
                           seed: int = 0) -> list[dict]:
    """Each episode: frames uint8 [T, V, size, size, 3], actions float [T, action_dim] in [-1, 1]."""
    rng = np.random.default_rng(seed)
    out, side = [], size // 5
    for e in range(episodes):
        pos = rng.uniform(side, size - 2 * side, 2)
        color = rng.integers(80, 256, 3)
        frames, actions = [], []
        for _ in range(length):
            a = np.zeros(action_dim, np.float32)
            a[:2] = rng.uniform(-1, 1, 2)
            img = np.full((size, size, 3), 20, np.uint8)
            x, y = pos.astype(int)
            img[y:y + side, x:x + side] = color
            frames.append(np.stack([img if v == 0 else img[:, ::-1] for v in range(views)]))
            actions.append(a)
            pos = np.clip(pos + a[:2] * size / 8, 0, size - side)
        out.append({"trajectory_id": e, "frames": np.stack(frames), "actions": np.stack(actions)})
    return out


def transitions(episodes: list[dict], horizon: int, action_steps: int) -> Transitions:
    frames, future, actions, episode = [], [], [], []
    for ep in episodes:
        T = len(ep["frames"])
        for t in range(T):
            frames.append(ep["frames"][t])
            future.append(ep["frames"][min(t + horizon, T - 1)])
            actions.append(ep["actions"][np.minimum(np.arange(t, t + action_steps), T - 1)])
            episode.append(ep["trajectory_id"])
    return Transitions(np.stack(frames), np.stack(future), np.stack(actions), np.asarray(episode))


def samples(episodes: list[dict], clip_frames: int = 1) -> list[dict]:
    """Cache-builder samples: one per frame, with `clip` (last T frames) when clip_frames > 1."""
    out = []
    for ep in episodes:
        fr = ep["frames"]
        for t in range(len(fr)):
            s = {"images": fr[t], "trajectory_id": ep["trajectory_id"], "base_index": t, "instruction": "move",
                 "actions": ep["actions"][t:t + 1]}
            if clip_frames > 1:
                steps = np.maximum(np.arange(t - clip_frames + 1, t + 1), 0)
                s["clip"] = fr[steps].transpose(1, 0, 2, 3, 4)  # [V, T, H, W, 3]
            out.append(s)
    return out
