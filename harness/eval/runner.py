"""`evaluate`: one checkpoint x one eval seed x one device slot (x one shard) -> one run folder.

Idempotent (a complete record is not run again) and resumable (finished episodes are kept and
skipped). Outcomes are a function of (checkpoint, spec, eval seed, device): not of the number
of workers, the batching, the shard split or how often the run was interrupted.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from harness import results
from harness.config_schema import RunConfig
from harness.errors import ThawError
from harness.eval import external, records
from harness.eval.episodes import episode_list, shard_items
from harness.eval.executor import EpisodeExecutor, EpisodeSpec
from harness.eval.failures import FailureStreak
from harness.eval.fingerprint import device_fingerprint
from harness.eval.perturb import check_perturbation
from harness.eval.policies import SCRIPTED, PolicyRunner, checkpoint_id, resolve_checkpoint
from harness.eval.shards import shard_run_id
from harness.heap import no_collections, thaw
from harness.io import read_json_file
from harness.sim.registry import BENCHMARKS as SIM_BENCHMARKS
from harness.sim.registry import get_benchmark

# Benchmarks this process can roll out itself (harness.sim.registry). LIBERO and RoboCasa-GR1
# need their own Python environments: harness.eval.external serves the policy to their client.
BENCHMARKS = tuple(SIM_BENCHMARKS)
SLOT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,40}$")


def resolve_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ThawError(f"eval.device={name} but torch sees no CUDA device; use eval.device=cpu or auto")
    return name


def _check_benchmark(cfg: RunConfig) -> list[str]:
    if cfg.data.benchmark not in BENCHMARKS:
        raise ThawError(f"unknown benchmark '{cfg.data.benchmark}'; valid: {', '.join(BENCHMARKS)} (in-process), "
                        f"{', '.join(external.external_names())} (through their own client)")
    bench = get_benchmark(cfg.data.benchmark)
    return [t.name for t in bench.resolve_tasks(tuple(cfg.eval.tasks) or tuple(cfg.data.tasks))]


def _policy_meta(checkpoint: str) -> dict[str, Any]:
    """Identity and interface of what is evaluated, read without loading any weights."""
    if checkpoint in SCRIPTED:
        return {"kind": SCRIPTED[checkpoint], "id": checkpoint.replace(":", "-"), "path": checkpoint}
    folder = resolve_checkpoint(checkpoint)
    meta = read_json_file(folder / "policy.json", "policy metadata")
    head = meta["model"]["head"]
    imported = meta.get("imported") or {}
    found = re.search(r"step_(\d+)", str(folder))
    step = imported.get("step") if imported else int(found.group(1)) if found else None
    # "released": a published checkpoint imported here (thaw import), what Table II's dagger row selects
    return {"kind": "model", "id": checkpoint_id(folder), "path": str(folder), "folder": folder,
            "source": meta.get("source", "trained"), "model": meta["model"], "step": step,
            "action_dim": head["action_dim"],
            "state_dim": head["state_dim"], "chunk": head["chunk"], "views": tuple(meta["model"]["views"]),
            "image_size": meta["model"]["image_size"]}


def _check_interface(meta: dict[str, Any], benchmark: str) -> None:
    bench = get_benchmark(benchmark)
    ACTION_DIM, STATE_DIM = len(bench.action_names), len(bench.state_names)  # noqa: N806
    check_views = bench.check_views
    if meta["kind"] != "model":
        return
    if meta["action_dim"] != ACTION_DIM:
        raise ThawError(f"checkpoint {meta['path']} predicts {meta['action_dim']}-dim actions but benchmark "
                        f"{benchmark} takes {ACTION_DIM}-dim actions")
    if meta["state_dim"] != STATE_DIM:
        raise ThawError(f"checkpoint {meta['path']} expects a {meta['state_dim']}-dim state but benchmark "
                        f"{benchmark} gives {STATE_DIM}")
    check_views(meta["views"])


def eval_spec(cfg: RunConfig, meta: dict[str, Any], tasks: list[str], eval_seed: int) -> dict[str, Any]:
    e = cfg.eval
    return {"checkpoint_id": meta["id"], "benchmark": cfg.data.benchmark, "tasks": tasks,
            "episodes_per_task": e.episodes_per_task, "replan_every": e.replan_every, "max_steps": e.max_steps,
            "perturbation": e.perturbation, "eval_seed": eval_seed, "shards": e.shards, "shard": e.shard}


def base_run_id(spec: dict[str, Any], device_slot: str) -> str:
    """The run id of an evaluation (records.run_id); its shards share it as their base."""
    return records.run_id(spec, device_slot, "" if spec["perturbation"] == "none" else spec["perturbation"])


def evaluation_base_id(cfg: RunConfig, checkpoint: str, eval_seed: int, device_slot: str,
                       sequential: dict[str, Any] | None = None) -> str:
    """The run id an unsharded evaluation of `cfg` has: the base its shards merge into (`sequential`:
    that of an arm of a sequential comparison, as `evaluate` takes it)."""
    tasks = list(cfg.eval.tasks) if external.is_external(cfg.data.benchmark) else _check_benchmark(cfg)
    spec = eval_spec(cfg, _policy_meta(checkpoint), tasks, eval_seed)
    if sequential is not None:
        spec["sequential"] = sequential
    return base_run_id(spec, device_slot)


def evaluate(cfg: RunConfig, checkpoint: str, eval_seed: int, device_slot: str, out_dir: str | Path,
             tags: dict[str, Any] | None = None, progress: bool = False, stats: dict | None = None,
             render_every_step: bool = False, sequential: dict[str, Any] | None = None,
             upto: int | None = None) -> str:
    """`render_every_step` draws the cameras at every step, not only where the policy observes: the
    same episodes at the cost they had before rendering on demand (benchmarks compare the two).

    `sequential` (an arm of `thaw eval --compare`, harness.eval.compare): the comparison this
    evaluation belongs to, part of its spec (so of its run id: never the folder of a fixed-size
    evaluation) and of its tags. `upto`: run only episodes 0 .. upto-1 of each task now and leave
    the record open for the next round; the comparison closes it where it stops."""
    e = cfg.eval
    if not SLOT.match(device_slot):
        raise ThawError(f"device slot {device_slot!r} must be letters, digits, '.', '_' or '-'")
    if e.episodes_per_task < 1 or e.replan_every < 1 or e.workers < 0 or e.max_batch < 1 or e.env_slots < 1:
        raise ThawError("eval.episodes_per_task, eval.replan_every, eval.max_batch and eval.env_slots must be >= 1, "
                        "eval.workers >= 0")
    if external.is_external(cfg.data.benchmark):
        return _evaluate_external(cfg, checkpoint, eval_seed, device_slot, Path(out_dir), dict(tags or {}))
    tasks = _check_benchmark(cfg)
    check_perturbation(e.perturbation)
    meta = _policy_meta(checkpoint)
    _check_interface(meta, cfg.data.benchmark)
    spec = eval_spec(cfg, meta, tasks, eval_seed)
    if sequential is not None:
        spec["sequential"] = sequential
    items = shard_items(episode_list(tasks, e.episodes_per_task), e.shard, e.shards)
    run_id = shard_run_id(base_run_id(spec, device_slot), e.shard, e.shards)
    out_dir = Path(out_dir)
    folder = results.run_dir(out_dir, run_id)
    if records.is_complete(folder):
        return run_id
    final = upto is None or upto >= e.episodes_per_task
    if not final:
        items = [item for item in items if item[1] < upto]

    exec_spec = _episode_spec(cfg, meta, eval_seed, render_every_step)
    # env workers start first: they build their envs (seconds each) while this process imports
    # torch and loads the policy
    pool = _start_workers(exec_spec, items, e.workers, e.env_slots)
    try:
        # torch, transformers and the policy: out of the collector's walks until the run ends
        with no_collections(then_freeze=True):
            device = resolve_device(e.device)
            # the policy loads before the record exists: a checkpoint that cannot be read leaves no folder
            runner = PolicyRunner(meta["folder"], device) if meta["kind"] == "model" else None
        run = results.RunRecord(run_id=run_id, kind="eval", config=external.recorded_config(cfg, meta),
                                tags={**(tags or {}), **({"sequential": sequential} if sequential else {})},
                                checkpoint={"id": meta["id"], "path": meta["path"], "step": meta.get("step"),
                                            "source": meta.get("source", "scripted")})
        record = results.EvalRecord(run_id=run_id, checkpoint_id=meta["id"], benchmark=cfg.data.benchmark,
                                    eval_seed=eval_seed, device_slot=device_slot, device=device_fingerprint(device),
                                    episodes_per_task=e.episodes_per_task, replan_every=e.replan_every,
                                    complete=False)
        done = records.open_run(out_dir, run, record, spec)
        try:
            _run_episodes(cfg, exec_spec, out_dir, folder, run_id, items, done, runner, pool, progress, stats)
        except BaseException:
            records.abandon(out_dir, run_id)
            raise
    finally:
        thaw()
        if pool is not None:
            pool.close()
    if final:
        records.finish(out_dir, record, items)
    else:  # the next round reopens it
        records.pause(out_dir, run_id)
    return run_id


def _episode_spec(cfg: RunConfig, meta: dict[str, Any], eval_seed: int, render_every_step: bool) -> EpisodeSpec:
    e = cfg.eval
    return EpisodeSpec(
        kind=meta["kind"], benchmark=cfg.data.benchmark, eval_seed=eval_seed, replan_every=e.replan_every,
        max_steps=e.max_steps, perturbation=e.perturbation,
        image_size=meta.get("image_size", cfg.data.camera_size), views=meta.get("views", ("agentview",)),
        chunk=meta.get("chunk", cfg.model.head.chunk), action_dim=cfg.model.head.action_dim,
        video_episodes=e.video_episodes, render_every_step=render_every_step)


def _start_workers(spec: EpisodeSpec, items: list[tuple[str, int]], workers: int, slots: int = 1):
    """The env worker pool for `items` (None in-process): started before anything is known to be
    left to do, since a resumed run's finished episodes are read only once the record is open."""
    if workers == 0 or not items:
        return None
    from harness.eval.workers import EnvWorkerPool, warm_tasks

    n = min(workers, len(items))
    slots = min(slots, -(-len(items) // n))
    return EnvWorkerPool(spec, n, warm_tasks(spec, items, n, slots), slots=slots)


def _run_episodes(cfg, exec_spec, out_dir, folder, run_id, items, done, runner, pool, progress, stats) -> None:
    e = cfg.eval
    todo = [item for item in items if item not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), initial=len(items) - len(todo), desc=f"eval {run_id[:40]}", dynamic_ncols=True)

    def on_episode(item, row, frames):
        if frames:
            _write_video(folder / "videos" / f"{item[0]}-ep{item[1]:03d}.mp4", frames)
        records.append(out_dir, run_id, row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(success=row["success"])

    try:
        if pool is None:
            executor = EpisodeExecutor(exec_spec)
            ask = _failing_softly(runner) if runner else None
            try:
                for item in todo:
                    on_episode(item, *executor.run(item[0], item[1], ask))
            finally:
                if stats is not None:
                    stats["env_cpu_s"], stats["env_builds"] = executor.cpu_s(), executor.builds
                executor.close()
        else:
            # a resumed run may have less left than workers started: the idle ones just exit
            pool.run(todo, runner.infer if runner else None, on_episode, max_batch=e.max_batch,
                     max_wait_s=e.max_wait_ms / 1000, stats=stats)
    finally:
        if stats is not None and runner is not None:
            stats["policy_cpu"] = {b: list(c) for b, c in runner.cpu.items()}
        if bar is not None:
            bar.close()


def _failing_softly(runner: PolicyRunner):
    """runner.infer for one request, a failed call answered with a PolicyFailure (its episode ends as
    a policy error and the run goes on) until the policy has failed LIMIT times in a row."""
    streak = FailureStreak()

    def ask(request):
        try:
            chunk = runner.infer([request])[0]
        except Exception as exc:  # noqa: BLE001 - recorded as the episode's end reason
            return streak.failed(exc, "policy_error")
        streak.ok()
        return chunk

    return ask


def _evaluate_external(cfg: RunConfig, checkpoint: str, eval_seed: int, device_slot: str, out_dir: Path,
                       tags: dict[str, Any]) -> str:
    """LIBERO / RoboCasa-GR1: the same run id and folder rules, the rollouts in the benchmark's client."""
    meta = _policy_meta(checkpoint)
    spec = eval_spec(cfg, meta, list(cfg.eval.tasks), eval_seed)
    shard_items([], cfg.eval.shard, cfg.eval.shards)  # the in-process shards' range check
    run_id = shard_run_id(base_run_id(spec, device_slot), cfg.eval.shard, cfg.eval.shards)
    if records.is_complete(results.run_dir(out_dir, run_id)):
        return run_id
    return external.evaluate_external(cfg, meta, resolve_device(cfg.eval.device), eval_seed, device_slot, out_dir,
                                      run_id, tags)


def _write_video(path: Path, frames: list) -> None:
    from harness.data.video import VideoWriter
    from harness.io import atomic_write
    from harness.sim import CONTROL_HZ

    def write(tmp: Path) -> None:
        h, w = frames[0].shape[:2]
        writer = VideoWriter(tmp, CONTROL_HZ, h, w, codec="h264")
        writer.write(frames)
        writer.close()

    atomic_write(path, write)
