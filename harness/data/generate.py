"""`thaw data generate`: scripted demonstrations (or play rollouts) -> a LeRobot v3.0 dataset, resumable.

Each finished demonstration is written at once, atomically, as one .npz in a staging folder
beside the output (`.<name>.staging/<task>/<index>.npz`); a kill loses at most the episodes
in flight and never leaves half of one. When all are staged they are packed, in a fixed
order (task order, then index), into `.<name>.building/`, which is renamed to the output in
one step. Every episode depends only on (seed, task, index), so a resumed run ends with the
same dataset as an uninterrupted one.

Worker processes (harness.data.workers) each get an equal share of the cores
(harness.sim.cpu_share): rendering two cameras per step is CPU-bound, and N workers with a
full-machine thread pool each would only trade cores back and forth. Each keeps to the tasks
whose env it has built.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from harness.data.episode import Episode
from harness.data.workers import run_jobs
from harness.errors import ThawError
from harness.io import atomic_write_json as write_json
from harness.io import read_json_file
from harness.locks import claim
from harness.sim.registry import get_benchmark

MANIFEST = "thaw_generate.json"
KINDS = ("demos", "play")


@dataclass(frozen=True)
class GenerateSpec:
    tasks: tuple[str, ...]
    episodes_per_task: int
    seed: int = 0
    camera_size: int = 64
    views: tuple[str, ...] = ("agentview", "wrist")
    noise: float = 0.05
    storage: str = "video"
    codec: str = "libx264rgb"
    benchmark: str = "tabletop-mini"
    # "demos": successful expert demonstrations (a failed attempt is retried from the next seed);
    # "play": noisy expert rollouts kept whatever their outcome (collect.PLAY_NOISE), a corpus
    # for training a world model on more than the demonstrations show
    kind: str = "demos"
    max_steps: int | None = None  # per-episode step cap (default: the task's limit)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ThawError(f"unknown dataset kind '{self.kind}'; choose one of {', '.join(KINDS)}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ThawError(f"max_steps must be a positive number of steps, got {self.max_steps}")

    def as_json(self) -> dict:
        d = json.loads(json.dumps(asdict(self)))
        # manifests written before these fields existed stay valid
        for key, default in (("benchmark", "tabletop-mini"), ("kind", "demos"), ("max_steps", None)):
            if d[key] == default:
                del d[key]
        return d

    @classmethod
    def from_config(cls, cfg, tasks=None, episodes=None, seed=None, kind: str = "demos",
                    max_steps: int | None = None) -> GenerateSpec:
        d = cfg.data
        bench = get_benchmark(d.benchmark)
        names = tuple(t.name for t in bench.resolve_tasks(tuple(tasks or d.tasks)))
        bench.check_views(cfg.model.views)
        return cls(names, episodes if episodes is not None else d.episodes_per_task, d.seed if seed is None else seed,
                   d.camera_size, tuple(cfg.model.views), d.expert_noise, d.storage, d.video_codec, d.benchmark,
                   kind, max_steps)


def _paths(out: Path) -> tuple[Path, Path]:
    return out.parent / f".{out.name}.staging", out.parent / f".{out.name}.building"


def staged_path(staging: Path, task: str, index: int) -> Path:
    return staging / task / f"{index:06d}.npz"


# --- worker processes ------------------------------------------------------------------------
_ENVS: dict = {}  # the env of this process's current task (a worker's, or the driver's running the jobs itself)


def _close_envs() -> None:
    while _ENVS:
        _ENVS.popitem()[1].close()


def _run_job(job: tuple[dict, str, int, str]) -> tuple[str, int, int]:
    """In a worker: make (or reuse) the task's env, collect one demo, stage it. Returns its length."""
    from harness.data.collect import collect_demo, collect_play

    spec_json, task, index, staging = job
    spec = GenerateSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec_json.items()})
    # one env per distinct build, so two generations in one process (demos, then a capped corpus)
    # never share an env built for the other's settings; and one at a time: jobs come task by
    # task, so a process that moves on never needs the last task's env (hundreds of MB) again
    key = (spec.benchmark, task, spec.camera_size, spec.views, spec.max_steps)
    env = _ENVS.get(key)
    if env is None:
        _close_envs()
        bench = get_benchmark(spec.benchmark)
        # a cap caps: one above a task's own step limit (a corpus cap set for the longest tasks) keeps that limit
        cap = bench.step_limits((task,), spec.max_steps)[task]
        env = _ENVS[key] = bench.make_env(task, image_size=spec.camera_size, views=spec.views, max_steps=cap)
    ep = collect_play(env, spec.seed, index) if spec.kind == "play" else collect_demo(env, spec.seed, index, spec.noise)
    ep.save(staged_path(Path(staging), task, index))
    return task, index, len(ep)


# --- driver -------------------------------------------------------------------------------------
def _is_complete(out: Path, spec: GenerateSpec) -> bool:
    info, manifest = out / "meta/info.json", out / "meta" / MANIFEST
    if not info.is_file():
        return False
    if not manifest.is_file() or read_json_file(manifest, "generation settings") != spec.as_json():
        raise ThawError(f"'{out}' already holds a dataset made with other settings; choose another --out or delete it")
    return True


def generate(out: str | Path, spec: GenerateSpec, workers: int = 1, progress: bool = True) -> dict:
    """Make the dataset at `out` (or finish a killed run). Returns a summary with timings."""
    out = Path(out)
    if _is_complete(out, spec):
        return {"out": str(out), "episodes": 0, "already_complete": True, "seconds": 0.0}
    with claim(out, "dataset generation"):  # one generator per folder; a second one is told so
        return _generate(out, spec, workers, progress)


def _generate(out: Path, spec: GenerateSpec, workers: int, progress: bool) -> dict:
    if _is_complete(out, spec):  # finished while this process waited to start
        return {"out": str(out), "episodes": 0, "already_complete": True, "seconds": 0.0}
    if out.exists() and any(out.iterdir()):
        raise ThawError(f"'{out}' exists and is not a dataset made by `thaw data generate`; choose another --out")
    staging, building = _paths(out)
    fresh = not staging.exists()
    try:
        return _generate_into(out, spec, workers, progress, staging, building)
    except BaseException:
        # a start that failed before any demonstration was staged leaves no staging folder behind
        if fresh and staging.is_dir() and not any(staging.rglob("*.npz")):
            shutil.rmtree(staging, ignore_errors=True)
        raise


def _generate_into(out: Path, spec: GenerateSpec, workers: int, progress: bool, staging: Path,
                   building: Path) -> dict:
    staging.mkdir(parents=True, exist_ok=True)
    manifest = staging / MANIFEST
    if manifest.is_file() and read_json_file(manifest, "generation settings") != spec.as_json():
        raise ThawError(f"'{staging}' holds a killed run with other settings; rerun with those or delete the folder")
    if not manifest.is_file():
        write_json(manifest, spec.as_json())

    _drop_damaged(staging, spec)
    todo = [(t, i) for t in spec.tasks for i in range(spec.episodes_per_task)
            if not staged_path(staging, t, i).is_file()]
    # each task's jobs together, longest tasks first (step limit as the measure): one process then
    # keeps one env at a time, and with workers the run does not end on one of them finishing a
    # long demo while the others idle (the limits weigh harness.data.workers' choice too); the
    # dataset's order is fixed in _finalize
    limit = get_benchmark(spec.benchmark).step_limits(spec.tasks, spec.max_steps)
    jobs = [(spec.as_json(), t, i, str(staging)) for t, i in sorted(todo, key=lambda job: -limit[job[0]])]
    start, frames = time.perf_counter(), {t: 0 for t in spec.tasks}
    if jobs:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"demos -> {out.name}", unit="demo", disable=not progress)
        if workers <= 1:
            try:
                for task, _, n in map(_run_job, jobs):
                    frames[task] += n
                    bar.update()
            finally:  # the caller goes on (training, the next benchmark row) without an idle env's memory
                _close_envs()
        else:  # each worker kept to the tasks whose env it has built (harness.data.workers)
            for task, _, n in run_jobs(jobs, workers, _run_job, task_of=lambda job: job[1], cost=limit):
                frames[task] += n
                bar.update()
        bar.close()
    seconds = time.perf_counter() - start
    _finalize(out, spec, staging, building)
    return {"out": str(out), "episodes": len(jobs), "frames": sum(frames.values()), "frames_per_task": frames,
            "demos_per_task": {t: sum(1 for j in todo if j[0] == t) for t in spec.tasks}, "seconds": seconds,
            "demos_per_min": 60 * len(jobs) / seconds if jobs and seconds > 0 else None, "already_complete": False}


def _staged_damage(path: Path) -> str | None:
    """Why a staged demonstration cannot be read (a cut file, a changed byte: every member's CRC is
    checked), or None when it is whole."""
    import zipfile
    import zlib

    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
        return None if bad is None else f"member {bad} fails its CRC"
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        return str(exc).splitlines()[0][:120] if str(exc).strip() else type(exc).__name__


def _drop_damaged(staging: Path, spec: GenerateSpec) -> None:
    """A resumed run records a damaged staged demonstration again instead of packing it: staged
    files are the run's own scratch, and each depends only on (seed, task, index)."""
    import sys

    for path in (staged_path(staging, t, i) for t in spec.tasks for i in range(spec.episodes_per_task)):
        if path.is_file() and (why := _staged_damage(path)) is not None:
            print(f"thaw: staged demonstration '{path}' is damaged ({why}); recording it again", file=sys.stderr)
            path.unlink()


def _load_staged(path: Path) -> Episode:
    import zipfile
    import zlib

    try:
        return Episode.load(path)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ThawError(f"staged demonstration '{path}' is damaged ({type(exc).__name__}); re-run the same "
                        "command: that demonstration is recorded again, the others are kept") from None


def _finalize(out: Path, spec: GenerateSpec, staging: Path, building: Path) -> None:
    from harness.data.lerobot_write import write_lerobot_v3

    if building.exists():
        shutil.rmtree(building)  # a killed finalize: start it over
    order = [staged_path(staging, t, i) for t in spec.tasks for i in range(spec.episodes_per_task)]
    episodes = (_load_staged(p) for p in order)
    bench = get_benchmark(spec.benchmark)
    write_lerobot_v3(building, episodes, fps=bench.control_hz, robot_type=bench.robot_type,
                     state_names=bench.state_names, action_names=bench.action_names, storage=spec.storage,
                     codec=spec.codec)
    write_json(building / "meta" / MANIFEST, spec.as_json())
    if out.exists():
        out.rmdir()  # empty (checked in generate)
    building.rename(out)  # the one step that makes the dataset appear
    shutil.rmtree(staging)
