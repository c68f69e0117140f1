"""Runs episodes where the environments live (the evaluating process, or one worker process).

It owns the env of the task it runs (built on first use; robosuite builds are slow, resets are
cheap with hard_reset=False) and makes the actor of each episode. An episode is a generator (`episode`)
that yields a trained policy's requests and is sent their chunks: `run` answers them with
`ask(request) -> chunk` (the PolicyRunner itself in-process), while an env worker keeps one
episode per executor in flight and answers them as the batcher replies. For the scripted
actors no request ever leaves the process.
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.eval.episodes import env_seed, policy_seed
from harness.eval.perturb import make_env
from harness.eval.policies import ExpertActor, ModelActor, RandomActor
from harness.eval.rollout import episode_steps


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
        self.closed_cpu_s = 0.0  # of the envs it has closed
        self.builds = 0  # envs built (a worker keeps to its task: harness.sim.affinity)

    def env(self, task: str):
        if task not in self.envs:
            # one env at a time: an executor moves to another task only once its own has no item
            # left (in-process: items come task by task), and each env holds hundreds of MB
            self.close()
            self.builds += 1
            s = self.spec
            # the scripted actors read privileged poses, not pixels: render only for a video
            cameras = s.kind == "model" or s.video_episodes > 0
            views = s.views if s.kind == "model" else (s.video_view,)
            self.envs[task] = make_env(task, s.perturbation, image_size=s.image_size, views=views,
                                       cameras=cameras, max_steps=s.max_steps, benchmark=s.benchmark)
        return self.envs[task]

    def run(self, task: str, episode: int, ask=None) -> tuple[dict, list]:
        """One episode, `ask(request) -> chunk` answering its policy requests as they come."""
        steps = self.episode(task, episode)
        try:
            request = next(steps)
            while True:
                request = steps.send(ask(request))
        except StopIteration as done:
            return done.value

    def episode(self, task: str, episode: int):
        """One episode as a generator: it yields each policy request (a trained policy's only; the
        scripted actors run to the end without yielding), is sent the chunk, and returns
        (row, frames)."""
        s = self.spec
        env = self.env(task)
        seed = env_seed(s.benchmark, task, episode)
        pseed = policy_seed(s.eval_seed, task, episode)
        if s.kind == "model":
            actor = ModelActor(pseed)
        elif s.kind == "expert":
            actor = ExpertActor(task, env, pseed)
        else:
            actor = RandomActor(pseed, s.chunk, s.action_dim)
        video = s.video_view if episode < s.video_episodes else None
        # the expert is closed-loop: its "chunk" is one action, whatever the replan interval
        steps = episode_steps(env, seed, 1 if s.kind == "expert" else s.replan_every, video, s.render_every_step)
        try:
            obs = next(steps)
            while True:
                chunk = (yield actor.request(obs)) if s.kind == "model" else actor.next_chunk(obs, env)
                obs = steps.send(chunk)
        except StopIteration as done:
            out, frames = done.value
        row = {"task": task, "suite": s.benchmark, "episode": episode, "seed": seed, "policy_seed": pseed,
               "variant": s.perturbation, **out}
        return row, frames

    def cpu_s(self) -> float:
        """CPU seconds its envs spent in resets and steps, renders included."""
        return self.closed_cpu_s + sum(env.cpu_s for env in self.envs.values())

    def close(self) -> None:
        for env in self.envs.values():
            self.closed_cpu_s += env.cpu_s
            env.close()
        self.envs.clear()
