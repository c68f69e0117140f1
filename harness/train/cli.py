"""`thaw train` and `thaw bench train-step`."""

from __future__ import annotations

import argparse

from harness.cli.args import add_config_args, bench_verbs, load_from_args, positive_int

PAPER_STUDENTS = ["paper-qwen35-0.8b", "paper-internvl-1b", "paper-qwen3vl-4b"]


def cmd_train(args: argparse.Namespace) -> int:
    from harness.train import train

    cfg = load_from_args(args)
    summary = train(cfg, args.run_dir)
    losses = {k: round(v, 5) for k, v in summary.get("final_losses", {}).items() if k.endswith("loss")}
    print(f"run {summary['run_dir']}: {summary['steps']} steps, final {losses}, checkpoint {summary['final_checkpoint']}")
    return 0


def cmd_bench_train_step(args: argparse.Namespace) -> int:
    import torch

    from harness.train import timing as bench_train

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_from_args(args)
    rows = bench_train.step_time(cfg, bench_train.RandomFrames(cfg), steps=args.steps, warmup=args.warmup,
                                 online_teacher=not args.no_online_teacher)
    print(bench_train.format_step_time(rows, f"{args.preset} on cpu"))
    return 0


def cmd_bench_memory(args: argparse.Namespace) -> int:
    import tempfile

    from harness.config import load_config
    from harness.train import memory

    for preset in args.preset or PAPER_STUDENTS:
        cfg = load_config(preset, overrides=args.overrides)
        print(memory.format_budgets(preset, memory.budgets(cfg, gpus=args.gpus)))
        if args.load:
            with tempfile.TemporaryDirectory(prefix="thaw-memory-", dir=args.scratch) as tmp:
                folders = memory.save_random_student(cfg, tmp)
                peaks = {kind: memory.load_peak(kind, folder, preset) for kind, folder in folders.items()}
            print(memory.format_load_peaks(preset, peaks))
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

    p = bench_verbs(verbs).add_parser(
        "memory", help="training memory per GPU (weights, gradients, AdamW, activations) under ddp/fsdp x fp32/bf16")
    p.add_argument("--preset", action="append", default=None, metavar="P",
                   help="preset to count (repeatable; default: the three paper students)")
    p.add_argument("--gpus", type=positive_int, default=4, help="GPUs the run is spread over (the paper: 4)")
    p.add_argument("--load", action="store_true",
                   help="also save a random-weight copy of the student and measure the peak RSS of loading it")
    p.add_argument("--scratch", default=None, help="folder for that copy (default: the system temp folder)")
    p.add_argument("overrides", nargs="*", help="dotted overrides applied to every preset (key=value)")
    p.set_defaults(func=cmd_bench_memory)
