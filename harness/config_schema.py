"""Typed, frozen configs for one run.

Every field has a default so a preset only states what differs. `harness.config` turns YAML
and dotted overrides into these classes and rejects unknown keys and wrong types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from harness.errors import ConfigError

Family = Literal["qwen3_vl", "qwen3_5", "internvl"]


@dataclass(frozen=True)
class BackboneConfig:
    family: Family = "qwen3_vl"
    # Local folder written by `save_pretrained` (config.json + weights). None builds the
    # architecture named by `arch` with random weights (tests, latency benchmarks).
    weights: str | None = None
    arch: str = "tiny"
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"
    image_mean: tuple[float, ...] = (0.5, 0.5, 0.5)
    image_std: tuple[float, ...] = (0.5, 0.5, 0.5)
    gradient_checkpointing: bool = False
    freeze_vision: bool = False


@dataclass(frozen=True)
class Gr00tHeadConfig:
    """What GR00T N1.5's flow-matching head (`model.head.kind: gr00t_n15`) needs beyond the shared
    fields, named after StarVLA's `framework.action_model` keys. The shared fields of `HeadConfig`
    size the rest: hidden = heads x attention_head_dim (the DiT width, StarVLA's
    input_embedding_dim), layers (num_layers), heads (num_attention_heads), mlp_ratio (the
    feed-forward's width over hidden), chunk (action_horizon), flow_steps (num_inference_timesteps),
    beta_alpha / beta_beta / beta_s (noise_beta_alpha / noise_beta_beta / noise_s)."""

    mlp_hidden: int = 64  # hidden_size: inner width of the state encoder and action decoder MLPs
    output_dim: int = 64  # diffusion_model_cfg.output_dim: the DiT's output width (the decoder's input)
    future_tokens: int = 4  # num_target_vision_tokens: learned tokens between the state and action tokens
    add_pos_embed: bool = True  # a learned position embedding over the action tokens
    max_seq_len: int = 32  # its rows
    interleave_self_attention: bool = True  # odd blocks self-attend instead of cross-attending
    # diffusion_model_cfg.positional_embeddings: a sinusoidal table added inside every block
    block_positions: Literal["none", "sinusoidal"] = "none"
    max_block_positions: int = 512  # max_num_positional_embeddings: that table's rows
    use_state: bool = True  # a state token leads the sequence (StarVLA: state_dim set)
    dropout: float = 0.0  # diffusion_model_cfg.dropout, in training only (StarVLA's default: 0.2)
    final_dropout: bool = True  # also drop after attention and at the feed-forward's end
    attention_bias: bool = True
    timestep_buckets: int = 1000  # num_timestep_buckets: the flow time is discretised to these


@dataclass(frozen=True)
class HeadConfig:
    """The flow-matching action expert: this harness's DiT ("thaw") or GR00T N1.5's ("gr00t_n15",
    the head StarVLA's QwenGR00T uses, so its released checkpoints import weight for weight)."""

    kind: Literal["thaw", "gr00t_n15"] = "thaw"
    hidden: int = 64
    layers: int = 2
    heads: int = 4
    mlp_ratio: int = 4
    chunk: int = 8  # K: actions predicted per chunk
    action_dim: int = 7
    state_dim: int = 9
    flow_steps: int = 4  # Euler steps at inference, tau 1 -> 0
    # Training-time distribution of the flow time tau (tau=1 is noise, paper convention).
    # "beta" is GR00T's Beta(alpha, beta) on its data-time t, mapped to tau = 1 - t.
    time_sampling: Literal["uniform", "beta"] = "uniform"
    beta_alpha: float = 1.5
    beta_beta: float = 1.0
    beta_s: float = 0.999  # GR00T's noise_s: t = (s - u) / s, u ~ Beta(alpha, beta) clipped at s
    # L_act's reduction. "mean": over batch x chunk x action dims (GR00T's and StarVLA's practice,
    # and what lambda_align = 0.5 is balanced against). "squared_norm": the paper's Eq. (1) read
    # literally, ||v - (eps - a)||^2 summed over the chunk and action dims, averaged over the batch;
    # it scales L_act by K*A (112 for LIBERO's 16x7, 464 for RoboCasa-GR1's 16x29), so lambda's
    # relative weight shrinks by the same factor.
    action_loss: Literal["mean", "squared_norm"] = "mean"
    # Backbone layer the action head attends to: an index, a depth fraction, or "final".
    layer: int | str = "final"
    gr00t: Gr00tHeadConfig = field(default_factory=Gr00tHeadConfig)  # kind gr00t_n15 only


@dataclass(frozen=True)
class ModelConfig:
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    views: tuple[str, ...] = ("agentview", "wrist")
    image_size: int = 64
    max_instruction_tokens: int = 48
    padding_side: Literal["left", "right"] = "right"


@dataclass(frozen=True)
class AlignConfig:
    """The THAW term: lambda * (1 - cos(projector(pooled student view), teacher view))."""

    weight: float = 0.5
    # Student layer to align: an index into hidden states (0 = embeddings), a depth fraction
    # "1/3", "1/2", "2/3", or "final" (Table V).
    layer: int | str = "final"
    teacher: str | None = None
    teacher_dim: int | None = None  # D_t; read from the cache when training with one
    cache: str | None = None
    projector_hidden: int = 0  # 0: auto-size to max(D_s, D_t)

    def checked(self, stage: str) -> AlignConfig | None:
        """The one home of the lambda rule: None for a baseline (weight 0 needs nothing), else this
        config, refused in one line when it lacks what `stage` needs (ALIGN_NEEDS: a loaded config, a
        policy being built, a training start, a sweep about to build the cache)."""
        if self.weight == 0:
            return None
        what, ok = ALIGN_NEEDS[stage]
        if not ok(self):
            raise ConfigError(f"align.weight > 0 needs {_ALIGN_HOW[what]} (or set align.weight=0 for a baseline)")
        return self


# What lambda > 0 needs, by what is about to happen with the config
ALIGN_NEEDS = {
    # a config, a model: the projector is sized (D_s -> D_t), so D_t must be known or readable
    "config": ("teacher_dim or cache", lambda a: a.teacher_dim is not None or a.cache is not None),
    "model": ("teacher_dim", lambda a: a.teacher_dim is not None),
    # training reads the teacher's features from an offline cache
    "train": ("cache", lambda a: a.cache is not None),
    # a sweep builds the cache: it must know which teacher to run
    "cache": ("teacher", lambda a: a.teacher is not None),
}
_ALIGN_HOW = {"teacher_dim or cache": "align.teacher_dim (D_t) or align.cache (a cache states it)",
              "teacher_dim": "align.teacher_dim (D_t), or a cache that states it",
              "cache": "align.cache: build one with `thaw cache build`",
              "teacher": "align.teacher (name the teacher to cache)"}


@dataclass(frozen=True)
class DataConfig:
    benchmark: str = "tabletop-mini"
    dataset: str | None = None  # local dataset folder (LeRobot layout)
    tasks: tuple[str, ...] = ()
    episodes_per_task: int = 50
    num_workers: int = 0
    # generation (`thaw data generate`): seeds, rendering and storage of the demonstrations
    seed: int = 0
    workers: int = 1  # simulator processes while generating
    camera_size: int = 64  # rendered frame size; the loader resizes to model.image_size
    expert_noise: float = 0.05  # std of the Gaussian noise on the experts' translation commands
    storage: Literal["video", "image"] = "video"
    video_codec: Literal["libx264rgb", "h264"] = "libx264rgb"  # libx264rgb: lossless
    # reading: feature keys, view -> dataset camera mapping ("wrist=wrist_image"), normalisation
    state_key: str = "observation.state"
    action_key: str = "action"
    # GR00T layouts (meta/modality.json): keep these named parts, in this order (empty: all);
    # state_sin_cos replaces each state part by its sin then its cos (RoboCasa-GR1's 58-D state)
    state_parts: tuple[str, ...] = ()
    action_parts: tuple[str, ...] = ()
    state_sin_cos: bool = False
    camera_keys: tuple[str, ...] = ()
    state_norm: Literal["none", "mean_std", "min_max", "q01_q99"] = "mean_std"
    action_norm: Literal["none", "mean_std", "min_max", "q01_q99"] = "min_max"


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 200
    batch_size: int = 8  # effective batch: per_device_batch * accumulation * world size
    per_device_batch: int = 8
    lr: float = 1e-4
    backbone_lr: float | None = None  # None: same as lr
    head_lr: float | None = None
    projector_lr: float | None = None
    weight_decay: float = 0.01
    warmup_steps: int = 10
    min_lr_ratio: float = 0.1
    grad_clip: float = 1.0
    # random-shift augmentation: each training image is shifted by up to this many pixels (0: off;
    # harness.train.augment says why a few pixels matter to a student trained on few demonstrations)
    augment_shift: int = 0
    seed: int = 0
    checkpoint_every: int = 100
    keep_last: int = 2
    device: str = "auto"
    precision: Literal["fp32", "bf16"] = "fp32"
    # data parallelism over the processes of a multi-GPU job: "ddp" replicates the student on every
    # rank; "fsdp" (FSDP2) shards its parameters, gradients and optimizer state over the ranks (what
    # a 4B student needs on 80 GB cards). Both compute the same steps and write the same checkpoint layout.
    strategy: Literal["ddp", "fsdp"] = "ddp"
    log_every: int = 10
    # held-out validation: a seeded fraction of trajectories never trained on; every val_every
    # steps the sampled action chunks of up to val_samples of their frames are scored (MSE)
    val_fraction: float = 0.0
    val_every: int = 0
    val_samples: int = 64
    # stop with a clear message (keeping the last good checkpoint) on a NaN/inf loss
    stop_on_nonfinite: bool = True


@dataclass(frozen=True)
class TrackConfig:
    """wandb mirrors the run folder; the folder is the source of truth."""

    wandb: Literal["offline", "online", "disabled"] = "offline"
    project: str = "thaw"
    group: str | None = None  # the sweep cell, when run by a sweep
    tags: tuple[str, ...] = ()


@dataclass(frozen=True)
class EvalConfig:
    seeds: tuple[int, ...] = (0, 1)
    device_slots: tuple[str, ...] = ("local-a", "local-b")
    episodes_per_task: int = 10
    replan_every: int = 4
    max_steps: int | None = None
    tasks: tuple[str, ...] = ()  # empty: data.tasks, else every task of the benchmark
    # parallelism: env worker processes (0 = envs in the evaluating process) and episode shards
    workers: int = 0
    shards: int = 1
    shard: int = 0  # which slice of the (task, episode) list this job runs, 0 <= shard < shards
    max_batch: int = 16  # the policy answers up to this many worker requests at once
    # ... and waits at most this long for more to arrive. 0: what is already waiting, plus, where every core
    # has a worker and workers keep 2+ episodes in flight, the requests that come until one worker has
    # nothing left to step (harness.eval.workers); a fixed wait instead idles a worker that has one episode
    # in flight (measured on 2 cores, 2 workers, 1 slot: 2.05x one worker's episodes/min at 0 ms, 1.81x at 5)
    max_wait_ms: float = 0.0
    # episodes each env worker keeps in flight: while one waits for its chunk the worker steps another, so
    # its core does not idle on the policy (measured on 2 cores, 48 episodes: 1.21x one worker's episodes/min,
    # 1.15x two workers'; docs/benchmarks.md)
    env_slots: int = 2
    perturbation: str = "none"  # none | camera | lighting | distractor (see harness.eval.perturb)
    video_episodes: int = 0  # write an mp4 of the first N episodes per task
    device: str = "auto"  # torch device of the policy: auto = cuda when available, else cpu
    # libero / robocasa-gr1: the python of the benchmark's own environment that runs its client
    # ("" = the one `thaw env <benchmark>` makes by default)
    client_python: str = ""


@dataclass(frozen=True)
class ReproduceConfig:
    """What `thaw reproduce` runs around the student of this config: the training seeds of each arm,
    the teachers' play corpus and the teachers' own training. None of it changes what one run
    computes (a student's teacher is pinned by its cache's fingerprint), so a run's identity leaves
    this section out (harness.config.RESULT_NEUTRAL); the student's own sizes are train.*, data.*
    (its demonstrations) and eval.* (the protocol)."""

    train_seeds: tuple[int, ...] = (0, 1)  # one student per arm and seed, paired across arms
    corpus_episodes_per_task: int = 6  # play episodes of every task of the suite
    # step cap of a play episode: it must reach the later phases of the longest demonstrations
    # (stack and can-to-bin run about 100-210 steps), or the teachers never see them
    corpus_max_steps: int = 240
    corpus_seed: int = 1  # not data.seed: none of the corpus' initial states is a demonstration's
    teacher_steps: int = 300
    teacher_horizon: int = 4  # k: the world model predicts the frame k steps ahead (and the probe's target)
    # the world model moves the present frame's pixels along a flow it predicts from its latent and the
    # actions (harness.teachers.world_model); false: it only paints a residual on the present frame
    teacher_warp: bool = True
    teacher_seed: int = 0  # both teachers' initialisation and batches
    perturbation: str | None = None  # a perturbed re-evaluation of every checkpoint (harness.eval.perturb)


@dataclass(frozen=True)
class RunConfig:
    name: str = "run"
    description: str = ""
    out_dir: str = "runs"
    model: ModelConfig = field(default_factory=ModelConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    reproduce: ReproduceConfig = field(default_factory=ReproduceConfig)
