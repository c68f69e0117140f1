"""`thaw teacher train|init|bench` and `thaw cache build`: the frozen teachers, and the one pass that
runs one over a dataset to write its feature cache (the cache package itself never imports a teacher)."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.cache.cli import cache_verbs, info_line
from harness.cli.args import add_config_args, layer_arg, positive_float, positive_int
from harness.errors import ThawError


def _refuse_existing(out: str) -> None:
    """A teacher folder is written whole: one already holding files (another teacher, a policy) is never
    written over, and refused before any training."""
    from pathlib import Path

    from harness.errors import ThawError

    folder = Path(out).expanduser()
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise ThawError(f"--out '{folder}' already holds {'files' if folder.is_dir() else 'a file'}; "
                        "write the teacher to a new folder or delete that one first")


def cmd_teacher_train(args) -> int:
    from harness.data.dataset import dataset_from_args
    from harness.teachers.world_model import train_teacher

    _refuse_existing(args.out)
    cfg, ds = dataset_from_args(args)
    model, wm, metrics = train_teacher(cfg, ds, args.out, kind=args.kind, horizon=args.horizon,
                                       action_steps=args.action_steps, latent_channels=args.latent_channels,
                                       steps=args.steps, batch_size=args.batch_size, lr=args.lr, stride=args.stride,
                                       seed=args.seed, warp=args.warp)
    n = sum(p.numel() for p in model.parameters())
    if wm.kind == "world":
        ratio = metrics["heldout_future_mse"] / max(metrics["heldout_copy_present"], 1e-12)
        print(f"world model ({n:,} params, D_t={wm.dim}, k={wm.horizon}): held-out future MSE "
              f"{metrics['heldout_future_mse']:.5f} vs copy-the-present {metrics['heldout_copy_present']:.5f} "
              f"({ratio:.2f}x) on {metrics['heldout_frames']} frames -> {args.out}")
    else:
        print(f"control teacher ({n:,} params, D_t={wm.dim}, no future target): held-out reconstruction MSE "
              f"{metrics['heldout_loss']:.5f} -> {args.out}")
    return 0


def cmd_teacher_init(args) -> int:
    from harness.teachers.tiny import save_tiny_teacher

    _refuse_existing(args.out)
    out = save_tiny_teacher(args.teacher, args.out, image_size=args.image_size, seed=args.seed)
    print(f"wrote a random-weight tiny {args.teacher} teacher to {out}")
    return 0


def cmd_teacher_bench(args) -> int:
    from harness.teachers.timing import teacher_throughput

    print(teacher_throughput(args.teacher, args.weights, layer=layer_arg(args.layer), batch_size=args.batch_size,
                             image_size=args.image_size, clip_frames=args.clip_frames, iters=args.iters,
                             device=args.device))
    return 0


def cmd_cache_build(args) -> int:
    import torch

    from harness.data.dataset import dataset_from_args, dataset_identity
    from harness.teachers.extract import build_cache, parse_shard, with_clips
    from harness.teachers.registry import check_layer, load_teacher

    shard = parse_shard(args.shard)
    # the layer against the teacher's depth first (its config only): a layer it does not have is refused
    # before the dataset is opened (which may record a foreign dataset's digests) or anything is built
    check_layer(args.teacher, args.weights, layer_arg(args.layer))
    if args.device != "cpu" and not torch.cuda.is_available():
        raise ThawError(f"--device {args.device} requested but torch sees no CUDA device")
    cfg, ds = dataset_from_args(args)
    out = Path(args.out)
    teacher = load_teacher(args.teacher, args.weights, cfg.model.views, layer=layer_arg(args.layer),
                           clip_frames=args.clip_frames)
    if args.force:  # only once the teacher is known to load: a refused build keeps the old cache
        import shutil

        from harness.teachers.extract import shard_folder

        shutil.rmtree(shard_folder(out, shard), ignore_errors=True)
    teacher.to(args.device)
    name, version = dataset_identity(cfg.data.dataset)
    folder = build_cache(out, teacher, with_clips(ds, teacher.info.clip_frames), cfg.model.views, dataset=name,
                         dataset_version=version, dtype=args.dtype, batch_size=args.batch_size,
                         chunk_size=args.chunk_size, shard=shard)
    if shard[1] > 1:
        print(f"shard {shard[0]}/{shard[1]} done: {folder}; when all are, run `thaw cache merge {out}`")
    else:
        print(info_line(folder))
    return 0


def register(verbs) -> None:
    from harness.teachers.registry import TEACHERS

    names = ", ".join(TEACHERS)
    teacher = verbs.add_parser("teacher", help="frozen teachers: train the harness world model, make tiny ones, time them")
    tv = teacher.add_subparsers(dest="teacher_verb", required=True, metavar="ACTION")
    p = tv.add_parser("train", help="train the small world model (or its same-size control) on a dataset")
    add_config_args(p)
    p.add_argument("--out", required=True, help="teacher folder to write")
    p.add_argument("--dataset", help="LeRobot dataset folder (default: data.dataset of the config)")
    p.add_argument("--kind", choices=("world", "control"), default="world",
                   help="world: predict frame t+k from frame t and actions; control: reconstruct frame t only")
    p.add_argument("--horizon", type=positive_int, default=4, help="k, frames ahead (world model)")
    p.add_argument("--action-steps", type=positive_int, default=4, help="actions a[t:t+S] fed to the decoder")
    p.add_argument("--latent-channels", type=int, default=4, help="D_t = this x 4 x 4 at 64 px")
    p.add_argument("--steps", type=positive_int, default=1000)
    p.add_argument("--batch-size", type=positive_int, default=32)
    p.add_argument("--lr", type=positive_float, default=3e-3)
    p.add_argument("--stride", type=positive_int, default=1, help="use every N-th frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warp", action=argparse.BooleanOptionalAction, default=True,
                   help="world model: move the present frame's pixels along a predicted flow, then add a residual "
                        "(--no-warp: the residual only)")
    p.set_defaults(func=cmd_teacher_train)

    p = tv.add_parser("init", help="save a random-weight tiny teacher folder (tests, demos; no download)")
    p.add_argument("teacher", choices=("cosmos3-nano", "vjepa2-ac", "fast-wam"))
    p.add_argument("out")
    p.add_argument("--image-size", type=positive_int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_teacher_init)

    p = tv.add_parser("bench", help="teacher-pass throughput (frames/s) on random frames")
    p.add_argument("teacher", help=names)
    p.add_argument("weights", help="teacher folder")
    p.add_argument("--layer")
    p.add_argument("--batch-size", type=positive_int, default=8)
    p.add_argument("--image-size", type=positive_int, default=64)
    p.add_argument("--clip-frames", type=int, default=1)
    p.add_argument("--iters", type=positive_int, default=5)
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=cmd_teacher_bench)

    p = cache_verbs(verbs).add_parser("build", help="run a teacher over the dataset once and write the cache (resumable, shardable)")
    add_config_args(p)
    p.add_argument("out", help="cache folder")
    p.add_argument("--teacher", required=True, help=names)
    p.add_argument("--weights", required=True, help="teacher folder (from_pretrained / thaw teacher train)")
    p.add_argument("--layer", help="where to read (default: the paper's layer for the teacher)")
    p.add_argument("--clip-frames", type=int, default=1, help="frames of history for video teachers")
    p.add_argument("--dataset", help="LeRobot dataset folder (default: data.dataset of the config)")
    p.add_argument("--image-size", type=positive_int, help="frame size the teacher sees (default: model.image_size)")
    p.add_argument("--dtype", default="float16", choices=("float16", "float32"))
    p.add_argument("--batch-size", type=positive_int, default=16)
    p.add_argument("--chunk-size", type=positive_int, default=256, help="frames per committed chunk (resume granularity)")
    p.add_argument("--shard", default="0/1", help="I/N: build shard I of N (then `thaw cache merge`)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--force", action="store_true", help="discard an existing or unfinished build first")
    p.set_defaults(func=cmd_cache_build)
