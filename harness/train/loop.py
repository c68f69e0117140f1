"""The training loop of one run: `train(cfg, run_dir)`.

The run folder is self-describing and is the source of truth:

    config.yaml      the resolved config (a resume with a different config is refused)
    metrics.jsonl    one row per logged step
    checkpoints/     see harness.train.checkpoint
    done.json        written last; a finished run is not trained again

Determinism: which samples a step sees and every sample's flow noise/time are functions of
(seed, step) (harness.train.sampler), so a killed run resumed from its last checkpoint ends
bit-identical to an uninterrupted one, and N processes equal one process with N× accumulation.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tqdm import tqdm

from harness.batch import collate
from harness.config import config_to_dict, first_result_difference, from_dict
from harness.config_schema import RunConfig
from harness.errors import ConfigError, ThawError
from harness.eval.fingerprint import node_name
from harness.io import (
    atomic_write_json,
    atomic_write_text,
    child_folder,
    load_safetensors,
    load_yaml,
    read_json_file,
)
from harness.locks import acquire_claim, release_claim
from harness.models.policy import QwenGR00T, check_finite
from harness.tracking import MetricsLog, WandbMirror
from harness.train import checkpoint as ckpt
from harness.train import distributed as dist_utils
from harness.train import fsdp, validation
from harness.train.augment import random_shift, shift_offsets
from harness.train.optim import build_optimizer
from harness.train.sampler import StepSampler, flow_draws
from harness.train.schedule import accumulation_steps, lr_factor


class TrainingDiverged(ThawError):
    """The loss became NaN/inf; the last good checkpoint is kept."""


def check_same_config(stored: dict[str, Any], current: dict[str, Any], where: Path, finished: bool = False) -> None:
    """Refuse a run folder whose config differs from this one in a key that changes the result."""
    diff = first_result_difference(stored, current)
    if diff is not None:
        key, old, new = diff
        what = "is finished" if finished else "cannot be resumed"
        raise ConfigError(f"run folder {where} {what} with {key}={old!r}, but this run asks for {key}={new!r}; "
                          f"use a new run folder or restore the old value")


def _open_cache(cfg: RunConfig, dataset):
    """The teacher-feature cache for a distilled run (None for a baseline), checked against the run."""
    if cfg.align.checked("train") is None:
        return None, cfg
    from harness.cache import FeatureCache

    cache = FeatureCache.open(cfg.align.cache)
    fingerprint = getattr(dataset, "fingerprint", None)
    if not fingerprint:
        raise ConfigError(f"the dataset ({type(dataset).__name__}) has no fingerprint, so a teacher cache cannot be "
                          "checked against it; dataset readers provide `fingerprint` (a digest of what they read)")
    # the dataset's content, not its path: a cache of another dataset or another version is refused
    expected: dict[str, Any] = {"views": list(cfg.model.views), "dataset_version": fingerprint}
    if cfg.align.teacher:
        expected["teacher"] = cfg.align.teacher
    cache.check(expected)
    # every byte against meta.json's checksums, once per start: a flipped bit in features.bin would
    # otherwise train silently (hashing runs at disk speed, seconds for a paper-size cache)
    cache.verify()
    if cfg.align.teacher_dim not in (None, cache.teacher_dim):
        raise ConfigError(f"align.teacher_dim={cfg.align.teacher_dim} but the cache holds D_t={cache.teacher_dim}")
    align = dataclasses.replace(cfg.align, teacher_dim=cache.teacher_dim)
    return cache, dataclasses.replace(cfg, align=align)


def _default_dataset(cfg: RunConfig):
    from harness.data.dataset import dataset_from_config

    return dataset_from_config(cfg)


def train(cfg: RunConfig, run_dir: str | Path | None = None, dataset=None, progress: bool = True,
          on_validation=None) -> dict[str, Any]:
    """Train (or resume, or skip if finished) the run in `run_dir`; returns its summary.

    `on_validation(step, val_action_mse) -> bool` is called after each validation (rank 0);
    returning True stops the run there (checkpointed, `stopped_early` in the summary).
    """
    run_dir = Path(run_dir) if run_dir else child_folder(cfg.out_dir, cfg.name, "the run's name")
    done_file = run_dir / "done.json"
    if done_file.is_file():  # finished: the same run is not trained again; another one is refused
        config_file = run_dir / "config.yaml"
        if config_file.is_file():
            check_same_config(load_yaml(config_file, "run config"), config_to_dict(cfg), run_dir, finished=True)
        return read_json_file(done_file, "finished run summary")
    info = dist_utils.setup(cfg.train.device)
    finished = False
    claimed = False
    try:
        if info.is_main:  # one writer per run folder: a second `thaw train` on it is refused, not interleaved
            acquire_claim(run_dir, "training run")
            claimed = True
        summary = _train(cfg, run_dir, dataset, progress, info, on_validation)
        finished = True
        return summary
    finally:
        if claimed:
            release_claim(run_dir)
        # a finished run's ranks leave the group together: one rank destroying its gloo group while
        # another still works (rank 0 writes the summary) aborted a rank at exit (SIGABRT, once)
        dist_utils.teardown(synchronize=finished)


def normalization_of(dataset) -> dict[str, Any] | None:
    """The state/action statistics evaluation un-normalises with (None for a dataset without them)."""
    if not hasattr(dataset, "action_normalizer"):
        return None
    stats = dataset.source.stats()
    return {"state": {"mode": dataset.state_normalizer.mode, "stats": stats[dataset.source.state_key]},
            "action": {"mode": dataset.action_normalizer.mode, "stats": stats[dataset.source.action_key]}}


def train_step(model, optimizer, micro_batches, accum: int, params, grad_clip: float, autocast=None,
               ddp: bool = False) -> tuple[dict[str, float], torch.Tensor]:
    """One optimizer step's forward/backward over `accum` micro-batches, then gradient clipping.

    -> (losses averaged over the micro-batches, gradient norm). The caller steps the optimizer
    (after its non-finite check); `thaw bench train-step` times this same function.
    """
    # FSDP (ddp=False here) reduce-scatters every micro-batch: deferring it would keep full,
    # unsharded gradients on every rank, the memory FSDP is chosen to save
    optimizer.zero_grad(set_to_none=True)
    autocast = autocast if autocast is not None else nullcontext()
    sums: dict[str, float] = {}
    for m, batch in enumerate(micro_batches):
        sync = model.no_sync() if ddp and m < accum - 1 else nullcontext()
        with sync, autocast:
            out = model(batch)
            (out["loss"] / accum).backward()
        for k, v in out.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) / accum
    grad_norm = torch.nn.utils.clip_grad_norm_(params, grad_clip) if grad_clip > 0 else torch.tensor(0.0)
    return sums, fsdp.grad_norm_value(grad_norm)


@dataclass
class _Run:
    """What one training run holds while it runs (built by _setup, advanced by the loop)."""

    cfg: RunConfig
    run_dir: Path
    info: dist_utils.DistInfo
    accum: int
    dataset: Any
    cache: Any
    normalization: dict[str, Any] | None
    policy: QwenGR00T
    model: Any
    optimizer: Any
    scheduler: Any
    metrics: MetricsLog
    tracker: Any = None
    start: int = 0
    trainer_meta: dict[str, Any] = field(default_factory=dict)
    ranks: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ckpt_root(self) -> Path:
        return self.run_dir / "checkpoints"


def _setup(cfg: RunConfig, run_dir: Path, dataset, info: dist_utils.DistInfo) -> _Run:
    """Config check, dataset, cache, policy, optimizer and schedule of a run (nothing trained yet)."""
    accum = _resumable_accumulation(cfg, run_dir, info.world)
    cfg_dict = config_to_dict(cfg)
    config_file = run_dir / "config.yaml"
    if config_file.is_file():
        check_same_config(load_yaml(config_file, "run config"), cfg_dict, run_dir)
    if cfg.data.tasks:  # training reads no task list: a misspelt one must not pass unnoticed
        from harness.sim.registry import BENCHMARKS

        if cfg.data.benchmark in BENCHMARKS:
            BENCHMARKS[cfg.data.benchmark].resolve_tasks(cfg.data.tasks)
    dataset = dataset if dataset is not None else _default_dataset(cfg)
    _check_fits(cfg, dataset)
    cache, cfg = _open_cache(cfg, dataset)

    torch.manual_seed(cfg.train.seed)
    # fp32 master weights and optimizer state whatever model.backbone.dtype says (that is the dtype
    # evaluation and export load); train.precision=bf16 autocasts the forward/backward instead. An
    # AdamW step on bf16 weights rounds most late-schedule updates away.
    policy = QwenGR00T.build(cfg.model, cfg.align, dtype="float32").to(info.device)
    policy.train()
    if cfg.train.strategy == "fsdp" and info.world > 1:  # one process: nothing to shard over
        if not fsdp.available():
            raise ConfigError(f"train.strategy=fsdp needs torch.distributed.fsdp.fully_shard (torch>=2.6), "
                              f"this torch is {torch.__version__}; use train.strategy=ddp")
        fsdp.shard(policy, info, cfg.train.precision)  # in place, before the optimizer sees its parameters
    optimizer = build_optimizer(policy, cfg.train)
    t = cfg.train
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, t.steps, t.warmup_steps, t.min_lr_ratio))
    # written only now that dataset, cache and model are known to work: a start that fails above
    # leaves no config behind to refuse the corrected command
    if info.is_main and not config_file.is_file():
        atomic_write_text(config_file, yaml.safe_dump(cfg_dict, sort_keys=False))
    return _Run(cfg, run_dir, info, accum, dataset, cache, normalization_of(dataset), policy, policy, optimizer,
                scheduler, MetricsLog(run_dir / "metrics.jsonl"))


def _check_fits(cfg: RunConfig, dataset) -> None:
    """The dataset's state and action widths are the model's, checked on its first episode before
    anything is written (a mismatch would otherwise fail the first step, after config.yaml)."""
    source = getattr(dataset, "source", None)
    if source is None or not getattr(source, "episodes", None):
        return
    first = source.episodes[0]
    head = cfg.model.head
    for what, have, want, key in (("state", first.state.shape[-1], head.state_dim, "model.head.state_dim"),
                                  ("action", first.action.shape[-1], head.action_dim, "model.head.action_dim")):
        if have != want:
            raise ConfigError(f"dataset '{source.root}' has {what} width {have}, the model takes {want}; "
                              f"set {key}={have} (or choose the dataset's preset)")


def _resumable_accumulation(cfg: RunConfig, run_dir: Path, world: int) -> int:
    """Micro-batches per rank and step. The global batch and its sample order do not depend on the
    world size (harness.train.sampler), so a run resumes on any number of ranks that divides
    train.batch_size into whole per-device micro-batches; on any other it is refused here."""
    try:
        return accumulation_steps(cfg, world)
    except ConfigError as exc:
        last = ckpt.latest(run_dir / "checkpoints")
        saved = ckpt.saved_world(last) if last is not None else world
        if saved == world:
            raise
        raise ConfigError(f"run folder {run_dir} was checkpointed on {saved} ranks and cannot resume on {world}: "
                          f"{exc}") from None


def _world_change(run: _Run, saved: int, step: int) -> str:
    """The one line a resume on another world size logs: the batch is kept, where the RNG comes from."""
    t, world = run.cfg.train, run.info.world
    rng = (f"ranks {saved}..{world - 1} seed their RNGs from (seed, step, rank)" if world > saved
           else f"the RNG states of ranks {world}..{saved - 1} are not used")
    return (f"thaw: {run.run_dir}: world size changed from {saved} to {world} ranks at step {step}: same global "
            f"batch {t.batch_size} and sample order ({t.per_device_batch} per device x {world} ranks x {run.accum} "
            f"accumulation); {rng}")


def _resume(run: _Run) -> None:
    """Load the latest checkpoint of the run folder, if any: weights, optimizer, schedule, RNG, step.

    The checkpoint may come from another world size: its states are full ones, each rank it has an
    RNG state for restores it, and any other rank derives one from (seed, step, rank)."""
    last = ckpt.latest(run.ckpt_root)
    history = [[0, run.info.world]]  # [first step, world size] of each stretch of the run
    if last is not None:
        trainer = ckpt.verify(last)
        state = load_safetensors(last / "policy" / "model.safetensors", "checkpoint weights")
        check_finite(state, last / "policy" / "model.safetensors", "checkpoint weights")
        opt_state, rng = ckpt.load_states(last, run.info.rank)
        if fsdp.is_sharded(run.policy):  # the same full-state files, each rank keeping its shard
            fsdp.load_model_state(run.policy, state)
            fsdp.load_optimizer_state(run.policy, run.optimizer, opt_state["optimizer"])
        else:
            run.policy.load_state_dict(state, strict=True)
            run.optimizer.load_state_dict(opt_state["optimizer"])
        run.scheduler.load_state_dict(opt_state["scheduler"])
        run.start = int(trainer["step"])
        saved = ckpt.saved_world(last)
        if rng is not None:
            ckpt.set_rng_state(rng)
        else:
            ckpt.derive_rng_state(run.cfg.train.seed, run.start, run.info.rank)
        history = [list(h) for h in trainer.get("world_history", [[0, saved]])]
        if saved != run.info.world:
            history.append([run.start, run.info.world])
            if run.info.is_main:
                print(_world_change(run, saved, run.start), file=sys.stderr, flush=True)
    wandb_id = None
    if run.info.is_main:
        run.metrics.truncate_after(run.start - 1)
        run.tracker = WandbMirror(run.cfg.track, run.run_dir, run.cfg.name, config_to_dict(run.cfg))
        wandb_file = run.run_dir / "wandb_id.txt"
        wandb_id = wandb_file.read_text().strip() if wandb_file.is_file() else None
    strategy = "fsdp" if fsdp.is_sharded(run.policy) else "ddp" if run.info.world > 1 else "single"
    run.trainer_meta = {"wandb_id": wandb_id, "world_size": run.info.world, "accumulation": run.accum,
                        "strategy": strategy, "world_history": history}
    # which process ran each rank, where, from which step, and the parameter bytes it holds (its
    # shard under FSDP)
    run.ranks = dist_utils.gather_objects({"rank": run.info.rank, "node": node_name(), "pid": os.getpid(),
                                           "device": str(run.info.device), "resumed_from": run.start,
                                           "param_bytes": fsdp.local_param_bytes(run.policy)}, run.info)
    dist_utils.barrier(run.info)
    if run.info.world > 1 and not fsdp.is_sharded(run.policy):
        from torch.nn.parallel import DistributedDataParallel

        device_ids = [run.info.device.index] if run.info.device.type == "cuda" else None
        run.model = DistributedDataParallel(run.policy, device_ids=device_ids)


def _micro_batches(run: _Run, train_data, sampler: StepSampler, step: int):
    """The step's micro-batches of this rank: samples, their flow noise/time and teacher rows."""
    for positions in sampler.micro_batches(step, run.info.rank, run.info.world, run.accum):
        batch = collate([train_data[sampler.index(p)] for p in positions])
        batch["flow_noise"], batch["flow_tau"] = flow_draws(run.cfg.model.head, run.cfg.train.seed, positions)
        shift = run.cfg.train.augment_shift
        if shift > 0:
            offsets = shift_offsets(run.cfg.train.seed, positions, batch["images"].shape[1], shift)
            batch["images"] = random_shift(batch["images"], offsets, shift)
        if run.cache is not None:
            feats = run.cache.lookup(batch["trajectory_id"].numpy(), batch["base_index"].numpy())
            batch["teacher_features"] = torch.from_numpy(feats).float()
        yield batch


def _validate(run: _Run, val_pick, step: int, done: int, on_validation) -> bool:
    """Score the held-out frames; -> whether rank 0 asked to stop here."""
    t = run.cfg.train
    value = validation.sampled_action_error(run.policy, run.dataset, val_pick, t.per_device_batch, t.seed)
    stop = False
    if run.info.is_main:
        run.metrics.append({"step": step, "val_action_mse": value})
        run.tracker.log({"val_action_mse": value}, step)
        stop = bool(on_validation(done, value)) if on_validation is not None else False
    return bool(dist_utils.mean_across(torch.tensor([float(stop)]), run.info)[0] > 0)  # rank 0 decides


def _checkpoint(run: _Run, done: int) -> None:
    rngs = dist_utils.gather_objects(ckpt.rng_state_bytes(), run.info)
    states = {}
    if fsdp.is_sharded(run.policy):  # collectives: every rank takes part, rank 0 receives
        states = {"model_state": fsdp.full_model_state(run.policy),
                  "optimizer_state": fsdp.full_optimizer_state(run.policy, run.optimizer)}
    if run.info.is_main:
        ckpt.save(run.ckpt_root, done, run.policy, run.optimizer, run.scheduler, run.trainer_meta, rngs,
                  run.cfg.train.keep_last, normalization=run.normalization, **states)
    dist_utils.barrier(run.info)


def _summary(run: _Run) -> dict[str, Any]:
    t = run.cfg.train
    final = ckpt.latest(run.ckpt_root)
    rows = run.metrics.read() if run.info.is_main else []
    train_rows = [r for r in rows if "loss" in r]
    steps_done = int(json.loads((final / "trainer.json").read_text())["step"])
    # a stop asked for at the last step changes nothing: the run is complete
    summary = {"run_dir": str(run.run_dir), "steps": steps_done, "planned_steps": t.steps,
               "stopped_early": steps_done < t.steps, "final_checkpoint": str(final / "policy"),
               "final_losses": train_rows[-1] if train_rows else {}}
    val_rows = [r for r in rows if "val_action_mse" in r]
    if val_rows:
        summary["val_action_mse"] = val_rows[-1]["val_action_mse"]
    summary["ranks"] = run.ranks
    return summary


def _train(cfg: RunConfig, run_dir: Path, dataset, progress: bool, info: dist_utils.DistInfo,
           on_validation=None) -> dict[str, Any]:
    run = _setup(cfg, run_dir, dataset, info)
    _resume(run)
    cfg, t = run.cfg, run.cfg.train
    train_idx, val_idx = validation.split(run.dataset, t.val_fraction, t.seed)
    train_data = validation.Subset(run.dataset, train_idx) if len(val_idx) else run.dataset
    val_pick = np.random.default_rng(t.seed).permutation(val_idx)[:t.val_samples]
    sampler = StepSampler(len(train_data), t.batch_size, t.seed)
    autocast = (torch.autocast("cuda", dtype=torch.bfloat16)
                if t.precision == "bf16" and info.device.type == "cuda" else nullcontext())
    params = [p for p in run.policy.parameters() if p.requires_grad]

    bar = tqdm(total=t.steps, initial=run.start, desc=f"train {cfg.name}", disable=not (progress and info.is_main),
               dynamic_ncols=True)
    window = {"t0": time.perf_counter(), "samples": 0}
    for step in range(run.start, t.steps):
        sums, grad_norm = train_step(run.model, run.optimizer, _micro_batches(run, train_data, sampler, step),
                                     run.accum, params, t.grad_clip, autocast,
                                     ddp=info.world > 1 and not fsdp.is_sharded(run.model))
        reduced = dist_utils.mean_across(torch.tensor([sums[k] for k in sorted(sums)] + [float(grad_norm)]), info)
        losses = dict(zip(sorted(sums), reduced[:-1].tolist(), strict=True))
        if t.stop_on_nonfinite and not all(math.isfinite(v) for v in reduced.tolist()):
            bar.close()
            kept = ckpt.latest(run.ckpt_root)
            raise TrainingDiverged(
                f"loss became non-finite at step {step} ({', '.join(f'{k}={v}' for k, v in losses.items())}); "
                f"last good checkpoint: {kept if kept else 'none'}")
        run.optimizer.step()
        lrs = {g["name"]: g["lr"] for g in run.optimizer.param_groups if not g["name"].endswith("_no_decay")}
        run.scheduler.step()
        window["samples"] += t.batch_size
        bar.update(1)
        done = step + 1
        if info.is_main and (step % t.log_every == 0 or done == t.steps):
            elapsed = time.perf_counter() - window["t0"]
            row = {"step": step, **losses, "grad_norm": float(reduced[-1]),
                   **{f"lr/{k}": v for k, v in lrs.items()},
                   "samples_per_s": window["samples"] / elapsed if elapsed > 0 else 0.0}
            run.metrics.append(row)
            run.tracker.log(row, step)
            bar.set_postfix(loss=f"{losses['loss']:.4f}")
            window = {"t0": time.perf_counter(), "samples": 0}
        stop = False
        if t.val_every and len(val_pick) and (done % t.val_every == 0 or done == t.steps):
            stop = _validate(run, val_pick, step, done, on_validation)
        if done % t.checkpoint_every == 0 or done == t.steps or stop:
            _checkpoint(run, done)
        if stop:  # e.g. a pruned search trial: keep what was trained, say where it stopped
            break
    bar.close()
    summary = _summary(run)
    if info.is_main:
        run.tracker.finish()
        atomic_write_json(run_dir / "done.json", summary)
    return summary


class TrainJob:
    """A submitit-callable training job; `checkpoint()` requeues it after preemption/timeout."""

    def __init__(self, config: dict[str, Any], run_dir: str):
        self.config = config
        self.run_dir = run_dir

    def __call__(self) -> dict[str, Any]:
        try:  # under submitit with several tasks, export the torch.distributed env
            import submitit

            if submitit.JobEnvironment().num_tasks > 1:
                submitit.helpers.TorchDistributedEnvironment().export()
                os.environ["MASTER_ADDR"] = dist_utils.slurm_node_address(os.environ["MASTER_ADDR"])
        except (ImportError, RuntimeError):
            pass
        return train(from_dict(RunConfig, self.config), self.run_dir, progress=False)

    def checkpoint(self, *args, **kwargs):
        import submitit

        # the run folder holds the latest checkpoint; the same job resumes from it
        return submitit.helpers.DelayedSubmission(TrainJob(self.config, self.run_dir))
