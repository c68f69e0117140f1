"""`thaw train` and `thaw bench train-step`."""

from __future__ import annotations

import argparse

from harness.cli.args import add_config_args, bench_verbs, load_from_args


def cmd_train(args: argparse.Namespace) -> int:
    from harness.train import train

    cfg = load_from_args(args)
    summary = train(cfg, args.run_dir)
    losses = {k: round(v, 5) for k, v in summary.get("final_losses", {}).items() if k.endswith("loss")}
    print(f"run {summary['run_dir']}: {summary['steps']} steps, final {losses}, checkpoint {summary['final_checkpoint']}")
    return 0


def cmd_bench_train_step(args: argparse.Namespace) -> int:
    import torch

    from harness.train import bench as bench_train

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_from_args(args)
    rows = bench_train.step_time(cfg, bench_train.RandomFrames(cfg), steps=args.steps, warmup=args.warmup,
                                 online_teacher=not args.no_online_teacher)
    print(bench_train.format_step_time(rows, f"{args.preset} on cpu"))
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("train", help="train a student (resumes a killed run in the same folder)")
    add_config_args(p)
    p.add_argument("--run-dir", default=None, help="run folder (default: OUT_DIR/NAME from the config)")
    p.set_defaults(func=cmd_train)

    p = bench_verbs(verbs).add_parser(
        "train-step", help="training step time: baseline vs distilled (cache) vs online teacher")
    add_config_args(p)
    p.add_argument("--steps", type=int, default=30, help="timed steps per variant (median reported)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--no-online-teacher", action="store_true", help="skip the online-teacher variant")
    p.set_defaults(func=cmd_bench_train_step)
