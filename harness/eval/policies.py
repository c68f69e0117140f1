"""What answers an observation with an action chunk: a trained policy, a scripted expert, noise.

All three go through the same rollout, records, shards and workers; they differ only in the
actor that turns an observation into a chunk. `PolicyRunner` is the one object that runs the
network (in-process, behind the worker batcher, and behind `thaw serve`), so the three paths
compute the very same actions for the same request.

A request: {"images": {view: uint8 HxWx3}, "state": float32[S] (raw), "instruction": str,
"noise_seed": int}. The flow's starting noise is drawn from `noise_seed` per request, so a
request's actions do not depend on which other requests share its batch.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import ThawError
from harness.eval.episodes import stable_seed
from harness.heap import no_collections
from harness.io import read_json_file

SCRIPTED = {"scripted:expert": "expert", "scripted:random": "random"}


def resolve_checkpoint(path: str) -> Path:
    """A policy folder (policy.json), or a training run folder (done.json -> final checkpoint)."""
    folder = Path(path)
    if (folder / "policy.json").is_file():
        return folder
    done = folder / "done.json"
    if done.is_file():
        final = Path(json.loads(done.read_text())["final_checkpoint"])
        if (final / "policy.json").is_file():
            return final
        raise ThawError(f"{done} names final checkpoint '{final}', which has no policy.json")
    if not folder.exists():
        raise ThawError(f"checkpoint '{path}' does not exist (give a policy folder, a run folder, "
                        f"or one of {', '.join(SCRIPTED)})")
    raise ThawError(f"'{path}' is neither a policy folder (policy.json) nor a finished run folder (done.json)")


IMPORT_LOCATIONS = ("run", "weights", "base_vlm")  # where an imported checkpoint's files were, not what they are


def checkpoint_id(folder: Path) -> str:
    """Content identity: the same weights + config + statistics give the same id wherever they live.
    policy.json's align.cache is where the teacher cache was on disk when training ran, not what the
    weights are, so it is left out (two sweeps keeping one cache in two places train one checkpoint);
    so are an imported checkpoint's folders (one released checkpoint imported from two copies is one
    checkpoint; its step and how it was converted stay in)."""
    h = hashlib.sha256()
    for name in ("policy.json", "model.safetensors", "normalization.json"):
        path = folder / name
        if path.is_file():
            h.update(name.encode())
            if name == "policy.json":
                meta = read_json_file(path, "policy metadata")
                if isinstance(meta.get("align"), dict):
                    meta["align"].pop("cache", None)
                if isinstance(meta.get("imported"), dict):
                    for where in IMPORT_LOCATIONS:
                        meta["imported"].pop(where, None)
                h.update(json.dumps(meta, sort_keys=True).encode())
                continue
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 22), b""):
                    h.update(block)
    return "ckpt-" + h.hexdigest()[:16]


class PolicyRunner:
    """A loaded QwenGR00T + its normalisation: batched requests in, raw-unit action chunks out."""

    def __init__(self, folder: str | Path, device: str = "cpu"):
        from harness.models.normalization import load_normalization

        self.folder = Path(folder)
        self.device = device
        with no_collections():  # torch's and transformers' imports and the weights: kept for the process's life
            import torch

            from harness.models.policy import QwenGR00T

            self.policy = QwenGR00T.from_pretrained(self.folder, device=device)
        self.state_norm, self.action_norm, self.normalization_path = load_normalization(self.folder)
        cfg = self.policy.cfg
        self.views, self.image_size = tuple(cfg.views), cfg.image_size
        self.chunk, self.action_dim, self.state_dim = cfg.head.chunk, cfg.head.action_dim, cfg.head.state_dim
        self._torch = torch
        # batch size -> [calls, CPU seconds]: what this policy's work cost in the process that ran
        # it, beside what it costs alone (harness.eval.timing)
        self.cpu: dict[int, list] = {}

    def metadata(self) -> dict[str, Any]:
        return {"chunk": self.chunk, "action_dim": self.action_dim, "state_dim": self.state_dim,
                "views": list(self.views), "image_size": self.image_size, "checkpoint": str(self.folder),
                "flow_steps": self.policy.cfg.head.flow_steps}

    def _noise(self, seed: int):
        g = self._torch.Generator().manual_seed(int(seed))
        return self._torch.randn((self.chunk, self.action_dim), generator=g)

    def infer(self, requests: list[dict]) -> list[np.ndarray]:
        t0 = time.process_time()
        answers = self._infer(requests)
        calls = self.cpu.setdefault(len(requests), [0, 0.0])
        calls[0] += 1
        calls[1] += time.process_time() - t0
        return answers

    def _infer(self, requests: list[dict]) -> list[np.ndarray]:
        torch = self._torch
        for r in requests:
            missing = [v for v in self.views if v not in r["images"]]
            if missing:
                raise ThawError(f"request lacks camera view '{missing[0]}' (policy views: {', '.join(self.views)})")
        images = np.stack([np.stack([r["images"][v] for v in self.views]) for r in requests])
        state = np.stack([self.state_norm.normalize(np.asarray(r["state"], np.float32)) for r in requests])
        noise = torch.stack([self._noise(r["noise_seed"]) for r in requests])
        chunks = self.policy.predict_action(images, [r["instruction"] for r in requests],
                                            torch.from_numpy(state), noise=noise)
        out = [self.action_norm.unnormalize(c) for c in chunks.float().cpu().numpy()]
        bad = next((i for i, a in enumerate(out) if not np.isfinite(a).all()), None)
        if bad is not None:  # NaN actions would step the simulator into a normal-looking failure
            raise ThawError(f"the policy produced non-finite actions (NaN or inf) for the request with noise_seed "
                            f"{requests[bad]['noise_seed']} (instruction {requests[bad]['instruction'][:40]!r}); "
                            "its input is far outside what the policy was trained on, or its weights or statistics are not usable")
        return out


# --- actors: one per episode, the rollout's only view of "the policy" --------------------------

class ModelActor:
    """Builds a trained policy's requests, one per chunk; whoever runs the episode answers them
    (the PolicyRunner in-process, the batcher for a worker, a socket for a client)."""

    def __init__(self, seed: int):
        self.seed, self.queries = seed, 0

    def request(self, obs: dict) -> dict:
        """The next policy request from `obs`: each carries its own noise seed, so the answer does
        not depend on when, or batched with what, it is computed."""
        request = {"images": obs["images"], "state": obs["state"], "instruction": obs["instruction"],
                   "noise_seed": stable_seed(self.seed, self.queries)}
        self.queries += 1
        return request


class ExpertActor:
    """The scripted expert of the task (privileged object poses), one action per chunk."""

    chunk = 1

    def __init__(self, task: str, env, seed: int, noise: float = 0.05):
        from harness.sim.registry import benchmark_of

        self.expert = benchmark_of(env).make_expert(task, env, seed, noise)

    def next_chunk(self, obs: dict, env) -> np.ndarray:
        return self.expert.act(env.raw_obs)[None]


class RandomActor:
    """Uniform actions in the env's [-1, 1] box: the floor a real policy must clear."""

    def __init__(self, seed: int, chunk: int, action_dim: int):
        self.rng, self.chunk, self.action_dim = np.random.default_rng(seed), chunk, action_dim

    def next_chunk(self, obs: dict, env) -> np.ndarray:
        return self.rng.uniform(-1, 1, (self.chunk, self.action_dim))
