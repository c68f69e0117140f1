"""What each stage job runs. Every job is a `StageCall`: an import path and JSON kwargs (so the
manifest describes jobs as data and any backend can rebuild them), which runs the target and
then writes a done marker atomically. The marker, not the scheduler, is what says "done", so
status works from any shell and a re-launch skips finished work on every backend.

Targets (all idempotent, so a requeue or a retry simply runs them again):
  CacheStage      build one teacher cache (harness.teachers), shared by every cell that needs it
  TrainStage      harness.train.TrainJob; resumable from its run folder, requeued on preemption
  EvalStage       resolve the trained checkpoint, call the evaluation job (injected by import path)
  AggregateStage  read the cell's evaluation records through harness.results, write a summary
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.eval.fingerprint import node_name
from harness.heap import no_collections
from harness.io import atomic_write_json, read_json_file
from harness.results import (
    SHARD_RUN,
    add_membership,
    iter_run_dirs,
    mean_std,
    read_episodes,
    read_eval,
    read_run,
    tag_values,
)

EVAL_TARGET = "harness.eval:EvalJob"  # the evaluation job EvalStage calls
STANDIN_EVAL_TARGET = "sweeps.standins:StandInEval"


def import_target(path: str):
    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ThawError(f"stage target '{path}' cannot be imported: {exc}") from None


def where_am_i() -> dict[str, Any]:
    return {"node": node_name(), "host": socket.gethostname(),
            "job_id": os.environ.get("SLURM_JOB_ID") or os.environ.get("SUBMITIT_LOCAL_JOB_ID"),
            "array_job": os.environ.get("SLURM_ARRAY_JOB_ID"), "array_task": os.environ.get("SLURM_ARRAY_TASK_ID"),
            "restart_count": int(os.environ.get("SLURM_RESTART_COUNT", "0") or 0)}


class StageCall:
    """A submitit-callable stage: run `target(**kwargs)()`, then write `done_file`."""

    def __init__(self, key: str, target: str, kwargs: dict[str, Any], done_file: str, threads: int = 1):
        self.key, self.target, self.kwargs, self.done_file, self.threads = key, target, kwargs, done_file, threads
        self._job = None

    def __call__(self) -> dict[str, Any]:
        from harness.locks import serialized

        done = Path(self.done_file)
        # two jobs of one shared node (two sweeps of a root launched at once; a duplicate submit) run it
        # one after the other: the second waits for the first and then finds it done. One lock per task
        # rank, so the tasks of one multi-process job do not wait for each other
        with serialized(done.with_suffix(f".rank{job_tasks()[0]}"), timeout=-1):
            return self._run(done)

    def _run(self, done: Path) -> dict[str, Any]:
        if done.is_file():  # a finished stage run again (retry, duplicate submit) does nothing
            return read_json_file(done, "stage done marker")
        # one thread per allotted CPU: stable timing, and the same float sums on every backend.
        # torch reads OMP_NUM_THREADS when first imported (the stages import it lazily, after this)
        os.environ["OMP_NUM_THREADS"] = str(self.threads)
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(self.threads)
        started = time.time()
        attempt = {"started": started, **where_am_i()}
        # the stage's imports (torch, transformers) live as long as this job's process: out of the
        # collector's walks from here on (harness.heap; an evaluation thaws them when it ends)
        with no_collections(then_freeze=True):
            self._job = import_target(self.target)(**self.kwargs)
        if hasattr(self._job, "before"):
            attempt.update(self._job.before())
        with open(done.with_suffix(".attempts.jsonl"), "a") as f:  # one line per (re)start
            f.write(json.dumps(attempt) + "\n")
        result = self._job()
        # a job of several tasks (data-parallel training, a sharded cache) is done when its rank 0 is:
        # the other ranks finish their part earlier and must not mark the stage done for it
        if job_tasks()[0] == 0:
            atomic_write_json(done, {"key": self.key, "result": _jsonable(result), "wall_s": time.time() - started,
                                     **where_am_i()})
        return result

    def checkpoint(self, *args, **kwargs):
        """submitit's preemption/timeout hook: requeue this same stage; it resumes from disk."""
        import submitit

        return submitit.helpers.DelayedSubmission(StageCall(self.key, self.target, self.kwargs, self.done_file,
                                                            self.threads))


def _jsonable(obj: Any) -> Any:
    try:
        json.dumps(obj)
        return obj
    except TypeError:
        return str(obj)


class CacheStage:
    def __init__(self, config: dict[str, Any], out: str, teacher: str, weights: str, layer=None,
                 clip_frames: int = 1, image_size: int | None = None, dtype: str = "float16", device: str = "auto"):
        self.config, self.out, self.teacher, self.weights = config, out, teacher, weights
        self.layer, self.clip_frames, self.image_size, self.dtype = layer, clip_frames, image_size, dtype
        self.device = device  # auto: the job's GPU when it has one (the teacher and every input go there)

    def __call__(self) -> dict[str, Any]:
        import dataclasses

        from harness.cache import merge_caches
        from harness.cache.writer import is_finished
        from harness.config import from_dict
        from harness.config_schema import RunConfig
        from harness.data.dataset import dataset_from_config, dataset_identity
        from harness.teachers.extract import build_cache, shard_folder, with_clips
        from harness.teachers.registry import load_teacher
        from harness.train.distributed import resolve_device

        if is_finished(self.out):
            return {"cache": self.out}
        rank, tasks, local = job_tasks()
        cfg = from_dict(RunConfig, self.config)
        if self.image_size:
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, image_size=self.image_size))
        ds = dataset_from_config(cfg)
        teacher = load_teacher(self.teacher, self.weights, cfg.model.views, layer=self.layer,
                               clip_frames=self.clip_frames)
        teacher.to(resolve_device(self.device, local))  # task k of a node on its GPU k
        name, version = dataset_identity(cfg.data.dataset)
        # N tasks (one per GPU) each build the shard (rank, N); rank 0 merges once every shard is done.
        # Shards resume on their own, so a requeued job redoes only what no task had committed.
        build_cache(self.out, teacher, with_clips(ds, teacher.info.clip_frames), cfg.model.views, dataset=name,
                    dataset_version=version, dtype=self.dtype, shard=(rank, tasks), progress=False)
        if tasks == 1:
            return {"cache": self.out}
        shards = [shard_folder(Path(self.out), (i, tasks)) for i in range(tasks)]
        if rank != 0:
            return {"cache": self.out, "shard": rank}
        deadline = time.time() + SHARD_WAIT_S
        while not all(is_finished(p) for p in shards):
            if time.time() > deadline:
                late = [str(p) for p in shards if not is_finished(p)]
                raise ThawError(f"cache shards unfinished after {SHARD_WAIT_S} s: {', '.join(late)}")
            time.sleep(2)
        merge_caches(shards, self.out)
        shutil.rmtree(shards[0].parent, ignore_errors=True)  # the merged cache holds every row; free the disk
        return {"cache": self.out, "shards": tasks}


SHARD_WAIT_S = 24 * 3600  # rank 0 waits for its sibling tasks at most this long (they run in the same job)


def job_tasks() -> tuple[int, int, int]:
    """(global rank, number of tasks, local rank) of this process in its submitit job; (0, 1, 0) outside one."""
    try:
        import submitit

        env = submitit.JobEnvironment()
        return int(env.global_rank), int(env.num_tasks), int(env.local_rank)
    except (ImportError, RuntimeError):
        return 0, 1, 0


class TrainStage:
    def __init__(self, config: dict[str, Any], run_dir: str):
        self.config, self.run_dir = config, run_dir

    def before(self) -> dict[str, Any]:
        """Which checkpoint this attempt starts from (0 = from scratch): evidence of a resume."""
        from harness.train import checkpoint as ckpt

        last = ckpt.latest(Path(self.run_dir) / "checkpoints")
        step = read_json_file(last / "trainer.json", "trainer state")["step"] if last is not None else 0
        return {"resume_step": int(step)}

    def __call__(self) -> dict[str, Any]:
        from harness.train.loop import TrainJob

        return TrainJob(self.config, self.run_dir)()


def final_checkpoint(train_run_dir: str | Path) -> str:
    done = Path(train_run_dir) / "done.json"
    if not done.is_file():
        raise ThawError(f"no finished training in {train_run_dir} (done.json missing)")
    return read_json_file(done, "training done marker")["final_checkpoint"]


class EvalStage:
    def __init__(self, impl: str, config: dict[str, Any], train_run_dir: str, eval_seed: int, device_slot: str,
                 out_dir: str, sizing: dict[str, Any] | None = None):
        # sizing (sweeps.eval_sizing): the workers, episodes in flight and batch its node's plan gives;
        # result-neutral settings, so the evaluation and its record are the same whatever they are
        if sizing and sizing.get("eval"):
            config = {**config, "eval": {**config["eval"], **sizing["eval"]}}
        self.impl, self.config, self.train_run_dir = impl, config, train_run_dir
        self.eval_seed, self.device_slot, self.out_dir = eval_seed, device_slot, out_dir

    def __call__(self):
        # the results store selects runs by these tags (sweep, cell, study; see harness/results.py)
        tags = dict(t.split("=", 1) for t in self.config["track"].get("tags", []) if "=" in t)
        job = import_target(self.impl)(self.config, final_checkpoint(self.train_run_dir), self.eval_seed,
                                       self.device_slot, self.out_dir, tags)
        return job()


def cell_eval_runs(results_root: str | Path, cell: str) -> list[Path]:
    """Eval runs filed under `cell` (their own tags or a membership): how aggregates written before
    their evaluations' done markers named the run found them."""
    root = Path(results_root)
    if not root.is_dir():
        return []
    return [d for d in iter_run_dirs(root) if read_run(d).kind == "eval" and cell in tag_values(d, "cell")]


def _run_of_done(done_file: str | Path, results_root: Path) -> Path | None:
    """The results-store folder an eval job's done marker names (its result: the run id written)."""
    done = Path(done_file)
    if not done.is_file():
        return None
    result = read_json_file(done, "stage done marker").get("result")
    run_id = result.get("run_id") if isinstance(result, dict) else result
    if not isinstance(run_id, str):
        return None
    m = SHARD_RUN.match(run_id)  # a job's slice: the evaluation is the merged run
    folder = results_root / (m["base"] if m else run_id)
    return folder if (folder / "run.json").is_file() else None


class AggregateStage:
    """Per-cell summary: success rate of each protocol run, mean and std (ddof=1) over them.

    The cell's evaluations are found through their jobs' done markers (`eval_done`): an evaluation
    shared with another cell or sweep was written under that one's tags, so this stage files it under
    this cell too (harness.results.add_membership), and the tables of both studies read it."""

    def __init__(self, results_root: str, cell: str, expected_runs: int, out: str,
                 eval_done: list[str] | None = None, membership: dict[str, Any] | None = None,
                 evals: list[str] | None = None, state_dir: str | None = None):
        self.results_root, self.cell, self.expected_runs, self.out = results_root, cell, expected_runs, out
        if evals is not None:  # done markers named by their keys (sweeps.graph), in the root's state folder
            eval_done = [f"{state_dir}/{k.replace('/', '__')}.done.json" for k in evals]
        self.eval_done, self.membership = eval_done, dict(membership or {})

    def _folders(self) -> list[Path]:
        if self.eval_done is None:  # a manifest planned before done markers were passed
            return sorted(cell_eval_runs(self.results_root, self.cell))
        root = Path(self.results_root)
        found = [f for f in (_run_of_done(d, root) for d in self.eval_done) if f is not None]
        if self.membership:
            for folder in found:
                add_membership(folder, self.membership)
        if len(found) >= self.expected_runs:
            return sorted(found)
        # done markers written before they named their run: the records filed under this cell
        return sorted(set(found) | set(cell_eval_runs(root, self.cell)))

    def __call__(self) -> dict[str, Any]:
        runs = []
        seen: set[tuple[str, int, str]] = set()
        for d in self._folders():
            ev = read_eval(d)
            # one evaluation per (checkpoint, eval seed, slot): the store is shared by every sweep of the
            # root, and an unfinished record is no run yet
            if not ev.complete or (ev.checkpoint_id, ev.eval_seed, ev.device_slot) in seen:
                continue
            seen.add((ev.checkpoint_id, ev.eval_seed, ev.device_slot))
            eps = read_episodes(d)
            runs.append({"run_id": ev.run_id, "checkpoint_id": ev.checkpoint_id, "eval_seed": ev.eval_seed,
                         "device_slot": ev.device_slot,
                         # records written before the fingerprint had "node" name only the host
                         "node": ev.device.get("node") or ev.device.get("host"), "episodes": len(eps),
                         "success_rate": 100.0 * sum(e["success"] for e in eps) / max(len(eps), 1)})
        if len(runs) != self.expected_runs:
            raise ThawError(f"cell {self.cell}: {len(runs)} evaluation runs in {self.results_root}, "
                            f"expected {self.expected_runs}")
        mean, std, _ = mean_std(r["success_rate"] for r in runs)
        summary = {"cell": self.cell, "runs": sorted(runs, key=lambda r: (r["eval_seed"], r["device_slot"])),
                   "mean": mean, "std": std}
        atomic_write_json(self.out, summary)
        return summary
