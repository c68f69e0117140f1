"""Stand-in stage targets: fast, deterministic, written through the real results store.

`StandInEval` has the signature the evaluation job will have
(`EvalJob(config_dict, checkpoint_dir, eval_seed, device_slot, out_dir, tags)`) and writes run.json,
eval.json and episodes.jsonl through harness.results, so the graph, dispatch, aggregation and
the analysis side can be exercised before (and independently of) real evaluation. Its episode
outcomes are a pure function of (checkpoint bytes, config, seed, slot): two backends that
trained the same checkpoint write the same records, apart from the device fingerprint.
`StandInTrain`/`StandInCache` are for dispatch tests that must not pay for torch.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.eval.fingerprint import node_name
from harness.eval.records import run_id as run_id_of
from harness.io import atomic_write_json
from harness.results import EvalRecord, RunRecord, write_eval, write_run


def _tree_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix in (".safetensors", ".bin", ".txt"):
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()[:16]


class StandInEval:
    def __init__(self, config: dict[str, Any], checkpoint_dir: str, eval_seed: int, device_slot: str, out_dir: str,
                 tags: dict[str, Any] | None = None):
        self.config, self.checkpoint_dir, self.tags = config, Path(checkpoint_dir), dict(tags or {})
        self.eval_seed, self.device_slot, self.out_dir = eval_seed, device_slot, out_dir

    def __call__(self) -> dict[str, Any]:
        cell = self.config["track"]["group"]
        run_id = run_id_of({"checkpoint_id": cell, "eval_seed": self.eval_seed, "standin": True}, self.device_slot)
        ckpt = _tree_digest(self.checkpoint_dir)
        episodes = []
        per_task = self._episodes_per_task()
        for t, (suite, task) in enumerate(self._tasks()):
            for e in range(per_task):
                h = hashlib.sha256(f"{ckpt}|{self.eval_seed}|{self.device_slot}|{task}|{e}".encode()).digest()
                episodes.append({"task": task, "suite": suite, "episode": e,
                                 "seed": 1000 * self.eval_seed + 10 * t + e, "success": h[0] < 160,
                                 "steps": 20 + h[1] % 30, "return": None, "wall_s": None})
        step = json.loads((self.checkpoint_dir.parent / "trainer.json").read_text()).get("step") \
            if (self.checkpoint_dir.parent / "trainer.json").is_file() else None
        write_run(self.out_dir, RunRecord(run_id, "eval", config=self.config, tags={**self.tags, "standin": True},
                                          checkpoint={"id": f"ckpt-{ckpt}", "path": str(self.checkpoint_dir),
                                                      "step": step}))
        device = {"node": node_name(), "cpu": platform.processor(),
                  "gpu": None, "slurm_job": os.environ.get("SLURM_JOB_ID")}
        write_eval(self.out_dir, EvalRecord(run_id, f"ckpt-{ckpt}", self.config["data"]["benchmark"], self.eval_seed,
                                            self.device_slot, device=device, episodes_per_task=per_task), episodes)
        return {"run_id": run_id, "success": sum(e["success"] for e in episodes), "episodes": len(episodes)}


    def _tasks(self) -> list[tuple[str, str]]:
        """(suite, task) pairs shaped like the benchmark's (LIBERO's 4 x 10, RoboCasa-GR1's 24), so the
        analysis averages stand-in records the way it averages real ones."""
        bench = self.config["data"]["benchmark"]
        if bench == "libero":
            from harness.benchmarks.libero import SUITES

            return [(s.name, f"{s.name}/{i}") for s in SUITES.values() for i in range(s.n_tasks)]
        if bench == "robocasa-gr1":
            from harness.benchmarks.robocasa import TASKS

            return [(bench, t) for t in TASKS]
        return [(bench, t) for t in (self.config["data"].get("tasks") or ["task_a", "task_b"])]

    def _episodes_per_task(self) -> int:
        # the shaped benchmarks take the config's budget; the others keep the stand-in's two
        if self.config["data"]["benchmark"] in ("libero", "robocasa-gr1"):
            return int(self.config["eval"]["episodes_per_task"])
        return 2


class StandInTrain:
    """Writes a fake finished run (done.json + a checkpoint file); fails while `<run_dir>/FAIL` exists."""

    def __init__(self, config: dict[str, Any], run_dir: str):
        self.config, self.run_dir = config, Path(run_dir)

    def __call__(self) -> dict[str, Any]:
        if (self.run_dir / "FAIL").exists():
            raise ThawError(f"stand-in training told to fail ({self.run_dir / 'FAIL'} exists)")
        time.sleep(float(os.environ.get("THAW_STANDIN_SLEEP", "0.2")))
        policy = self.run_dir / "checkpoints" / "step-1" / "policy"
        policy.mkdir(parents=True, exist_ok=True)
        (policy / "weights.txt").write_text(json.dumps(self.config, sort_keys=True))
        (policy.parent / "trainer.json").write_text('{"step": 1}')
        summary = {"run_dir": str(self.run_dir), "steps": 1, "final_checkpoint": str(policy)}
        atomic_write_json(self.run_dir / "done.json", summary)
        return summary


class StandInCache:
    def __init__(self, config: dict[str, Any], out: str, teacher: str, weights: str, **kwargs):
        self.out = Path(out)

    def __call__(self) -> dict[str, Any]:
        atomic_write_json(self.out / "standin.json", {"cache": str(self.out)})
        return {"cache": str(self.out)}
