"""One episode: reset from a seed, execute action chunks with a replan interval, report the outcome.

Chunked execution as in GR00T/pi0 evaluation: the actor returns K actions, the first
`replan_every` (at most K) are executed open-loop, then the actor is asked again from the
current observation. replan_every = 1 is fully closed-loop.

The env renders its cameras only at the steps whose observation the actor reads (the reset,
and the step that empties the action queue) or that a video records; every other step is
physics only (see harness.sim.env). `render_every_step` restores rendering at every step,
which yields the same images at the observed steps and so the same episode, at a higher cost.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np

from harness.eval.failures import PolicyFailure


def episode_steps(env, seed: int, replan_every: int, video_view: str | None = None,
                  render_every_step: bool = False):
    """One episode as a generator: it yields each observation the actor must answer, is sent the
    chunk (K x action_dim), and returns ({"success", "steps", "return", "wall_s", "queries",
    "actions_sha", "end_reason"[, "end_detail"]}, frames of `video_view` if asked). The end reason
    is one of harness.results.END_REASONS: a simulator exception or a non-finite action ends the
    episode as an error, recorded as such, instead of failing the run or passing for a failure; so does
    a PolicyFailure sent in place of a chunk (harness.eval.failures). The actor stays outside, so an env worker
    can keep several episodes in flight, stepping one while another's chunk is being computed.
    `wall_s` runs from the reset to the last step: waiting for chunks included, and in such a
    worker the other episodes' steps too."""
    if replan_every < 1:
        raise ValueError(f"replan_every must be >= 1, got {replan_every}")
    t0 = time.perf_counter()
    obs, _ = env.reset(seed)
    frames = [obs["images"][video_view]] if video_view else []
    queue: list[np.ndarray] = []
    digest = hashlib.sha256()  # of every executed action: equal digests mean equal trajectories
    steps, total, success, queries, reason, detail = 0, 0.0, False, 0, None, None
    while reason is None:
        if not queue:
            answer = yield obs
            if isinstance(answer, PolicyFailure):  # the policy call failed: an error, not a task failure
                reason, detail = answer.reason, answer.detail
                break
            chunk = np.asarray(answer, dtype=np.float64)
            if chunk.ndim != 2 or chunk.shape[1] != env.action_dim:
                raise ValueError(f"actor returned actions of shape {chunk.shape}, expected [K, {env.action_dim}]")
            queries += 1
            queue = list(chunk[:replan_every])
            if not np.isfinite(chunk[:replan_every]).all():
                # never sent to the simulator: the episode is an error of the policy, not a task failure
                reason, detail = "nonfinite_action", f"non-finite action in chunk {queries}"
                break
        action = queue.pop(0)
        digest.update(np.ascontiguousarray(action, dtype=np.float64).tobytes())
        # an empty queue means the actor observes the next observation (unless the episode ends)
        render = render_every_step or bool(video_view) or not queue
        try:
            obs, reward, terminated, truncated, info = env.step(action, render=render)
        except Exception as exc:  # the simulator failed: an error, counted apart from failures
            reason, detail = "env_error", f"{type(exc).__name__}: {exc}"[:300]
            break
        steps += 1
        total += float(reward)
        if video_view:
            frames.append(obs["images"][video_view])
        if terminated or truncated:
            success = bool(info["success"])
            reason = "success" if success else ("failure" if terminated else "step_limit")
    row = {"success": success, "steps": steps, "return": total, "wall_s": round(time.perf_counter() - t0, 4),
           "queries": queries, "actions_sha": digest.hexdigest()[:16], "end_reason": reason}
    if detail:
        row["end_detail"] = detail
    return row, frames
