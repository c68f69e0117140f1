"""Runs episodes where the environments live (the evaluating process, or one worker process).

It owns one env per task (built on first use; robosuite builds are slow, resets are cheap with
hard_reset=False) and makes the actor of each episode. For a trained policy the actor calls
`ask(request) -> chunk`, which is the PolicyRunner itself in-process or the batcher's queue
in a worker; for the scripted actors no request ever leaves the process.
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.eval.episodes import env_seed, policy_seed
from harness.eval.perturb import make_env
from harness.eval.policies import ExpertActor, ModelActor, RandomActor
from harness.eval.rollout import run_episode


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything a process needs to run any (task, episode) of one evaluation; picklable."""

    kind: str  # "model" | "expert" | "random"
    benchmark: str
    eval_seed: int
    replan_every: int
    max_steps: int | None
    perturbation: str
    image_size: int
    views: tuple[str, ...]
    chunk: int
    action_dim: int
    video_episodes: int = 0
    video_view: str = "agentview"
    render_every_step: bool = False  # the pre-on-demand cost, for benchmarks and the identity test


class EpisodeExecutor:
    def __init__(self, spec: EpisodeSpec):
        self.spec = spec
        self.envs: dict = {}

    def env(self, task: str):
        if task not in self.envs:
            s = self.spec
            # the scripted actors read privileged poses, not pixels: render only for a video
            cameras = s.kind == "model" or s.video_episodes > 0
            views = s.views if s.kind == "model" else (s.video_view,)
            self.envs[task] = make_env(task, s.perturbation, image_size=s.image_size, views=views,
                                       cameras=cameras, max_steps=s.max_steps, benchmark=s.benchmark)
        return self.envs[task]

    def run(self, task: str, episode: int, ask=None) -> tuple[dict, list]:
        s = self.spec
        env = self.env(task)
        seed = env_seed(s.benchmark, task, episode)
        pseed = policy_seed(s.eval_seed, task, episode)
        if s.kind == "model":
            actor = ModelActor(ask, pseed)
        elif s.kind == "expert":
            actor = ExpertActor(task, env, pseed)
        else:
            actor = RandomActor(pseed, s.chunk, s.action_dim)
        video = s.video_view if episode < s.video_episodes else None
        if s.kind == "expert":
            # the expert is closed-loop: its "chunk" is one action, whatever the replan interval
            out, frames = run_episode(env, actor, seed, 1, video, s.render_every_step)
        else:
            out, frames = run_episode(env, actor, seed, s.replan_every, video, s.render_every_step)
        row = {"task": task, "suite": s.benchmark, "episode": episode, "seed": seed, "policy_seed": pseed,
               "variant": s.perturbation, **out}
        return row, frames

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()
