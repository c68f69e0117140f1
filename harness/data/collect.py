"""Roll out a scripted expert in a TabletopEnv and record it as an Episode."""

from __future__ import annotations

import zlib

import numpy as np

from harness.data.episode import Episode
from harness.sim.env import TabletopEnv
from harness.sim.registry import benchmark_of

MAX_ATTEMPTS = 10  # an expert failure is retried from the next seed of that episode
# Play episodes cycle through these expert noise levels (std of the Gaussian added to every
# translation command, in units of the clipped action): mostly-competent attempts, perturbed
# attempts that often fail, and motion close to random. A world model trained on them sees the
# scenes' dynamics far from the demonstrations' narrow path.
PLAY_NOISE = (0.1, 0.4, 1.0)


def episode_seed(base_seed: int, task: str, index: int, attempt: int = 0) -> int:
    """A stable seed per (run seed, task, episode, attempt), independent of worker or order."""
    seq = np.random.SeedSequence([base_seed, zlib.crc32(task.encode()), index, attempt])
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def rollout(env: TabletopEnv, seed: int, noise: float, record: bool = True, objects: bool = False
            ) -> tuple[bool, Episode | None, int]:
    """One expert episode from `env.reset(seed)`; returns (success, episode or None, steps).
    `objects`: also record the moved object's position at every frame (where the task names one)."""
    obs, _ = env.reset(seed)
    expert = benchmark_of(env).make_expert(env.spec.name, env, seed, noise)
    states, actions, frames, positions = [], [], {v: [] for v in env.views}, []
    objects = objects and getattr(env, "object_position", lambda: None)() is not None
    success = False
    while True:
        action = expert.act(env.raw_obs).astype(np.float32)
        if record:
            if objects:
                positions.append(env.object_position())
            states.append(obs["state"])
            actions.append(action)
            for v in env.views:
                frames[v].append(obs["images"][v])
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            success = terminated
            break
    if not record:
        return success, None, env.t
    ep = Episode(obs["instruction"], np.stack(states), np.stack(actions), {v: np.stack(f) for v, f in frames.items()},
                 {"task": env.spec.name, "seed": seed, "success": success},
                 np.stack(positions) if objects else None)
    return success, ep, env.t


def collect_demo(env: TabletopEnv, base_seed: int, index: int, noise: float) -> Episode:
    """A successful demonstration for episode `index`, deterministic in its arguments."""
    for attempt in range(MAX_ATTEMPTS):
        seed = episode_seed(base_seed, env.spec.name, index, attempt)
        ok, ep, _ = rollout(env, seed, noise)
        if ok:
            ep.meta.update(index=index, attempt=attempt)
            return ep
    raise RuntimeError(f"expert for {env.spec.name} failed {MAX_ATTEMPTS} times on episode {index}")


def collect_play(env: TabletopEnv, base_seed: int, index: int) -> Episode:
    """A play episode for `index`: the expert at noise PLAY_NOISE[index % 3], recorded whatever its
    outcome, until success or the env's step limit. Deterministic in its arguments."""
    seed = episode_seed(base_seed, env.spec.name, index)
    noise = PLAY_NOISE[index % len(PLAY_NOISE)]
    _, ep, _ = rollout(env, seed, noise, objects=True)
    ep.meta.update(index=index, attempt=0, noise=noise)
    return ep
