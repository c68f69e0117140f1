"""The `thaw` command: one verb per action.

Verbs of `harness` are defined here; other packages (sweeps, analysis, paper_tables) add theirs
through the `thaw.commands` entry-point group, each a `register(verbs)` function taking the
argparse sub-parsers object, so `harness` never imports them.
Errors a user can cause (bad config, missing folders) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from importlib.metadata import entry_points

import yaml

from harness.errors import ThawError

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # weights come from local folders only

Command = Callable[[argparse.Namespace], int]


def add_config_args(p: argparse.ArgumentParser, preset_default: str | None = "tiny") -> None:
    p.add_argument("--preset", default=preset_default, help=f"named preset (see `thaw presets`; default {preset_default})")
    p.add_argument("--config", dest="config_file", help="YAML file layered over the preset")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="dotted overrides, e.g. train.steps=200")


def load_from_args(args: argparse.Namespace):
    """The RunConfig named by `--preset`, `--config` and the overrides of `add_config_args`."""
    from harness.config import load_config

    return load_config(args.preset, args.config_file, args.overrides)


def cmd_presets(args: argparse.Namespace) -> int:
    from harness.config import list_presets

    presets = list_presets()
    width = max(map(len, presets))
    for name, description in presets.items():
        print(f"{name:<{width}}  {description}")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    from harness.config import config_to_dict

    print(yaml.safe_dump(config_to_dict(load_from_args(args)), sort_keys=False), end="")
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    import torch

    from harness.eval.normalization import write_identity_normalization
    from harness.models.policy import QwenGR00T

    cfg = load_from_args(args)
    torch.manual_seed(cfg.train.seed)
    policy = QwenGR00T.build(cfg.model, cfg.align)
    out = policy.save_pretrained(args.out)
    # so `thaw serve` / `thaw eval` take the folder as it is (smoke tests); marked as identity statistics
    write_identity_normalization(out, cfg.model.head.state_dim, cfg.model.head.action_dim)
    n = sum(p.numel() for p in policy.parameters())
    print(f"wrote untrained {cfg.name} policy ({n:,} parameters, projector: {policy.projector is not None}, "
          f"identity normalization) to {out}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from harness.export import export_policy

    out = export_policy(args.checkpoint, args.out)
    print(f"exported deployable policy (projector dropped) to {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from harness import bench

    overrides = list(args.overrides)
    label = args.preset or "config"
    if args.random_weights:
        overrides.append("model.backbone.weights=null")
        label += " (random weights)"
    if args.device != "cpu":
        import torch

        if not torch.cuda.is_available():
            raise ThawError(f"--device {args.device} requested but torch sees no CUDA device; use --device cpu")
    results = bench.latency(args.preset, overrides, device=args.device, iters=args.iters, warmup=args.warmup,
                            threads=args.threads)
    print(bench.format_latency(results, label, args.device))
    return 0


def cmd_bench_train_step(args: argparse.Namespace) -> int:
    import torch

    from harness import bench_train

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_from_args(args)
    rows = bench_train.step_time(cfg, bench_train.RandomFrames(cfg), steps=args.steps, warmup=args.warmup,
                                 online_teacher=not args.no_online_teacher)
    print(bench_train.format_step_time(rows, f"{args.preset} on cpu"))
    return 0


def cmd_backbone_init(args: argparse.Namespace) -> int:
    from harness.models.backbone import save_random_backbone

    out = save_random_backbone(args.family, args.arch, args.out, image_size=args.image_size, seed=args.seed)
    print(f"wrote random-weight {args.family}/{args.arch} backbone (model + tokenizer) to {out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from harness.train import train

    cfg = load_from_args(args)
    summary = train(cfg, args.run_dir)
    losses = {k: round(v, 5) for k, v in summary.get("final_losses", {}).items() if k.endswith("loss")}
    print(f"run {summary['run_dir']}: {summary['steps']} steps, final {losses}, checkpoint {summary['final_checkpoint']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="thaw", description="THAW harness: world-model alignment for VLA students")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = verbs.add_parser("presets", help="list named presets, one line each")
    p.set_defaults(func=cmd_presets)

    p = verbs.add_parser("config", help="print the resolved config of a preset + overrides")
    add_config_args(p)
    p.set_defaults(func=cmd_config)

    p = verbs.add_parser("init", help="write an untrained policy folder for a preset")
    add_config_args(p)
    p.add_argument("--out", required=True, help="folder to write")
    p.set_defaults(func=cmd_init)

    p = verbs.add_parser("export", help="write the deployable policy of a checkpoint (projector dropped)")
    p.add_argument("checkpoint", help="policy/checkpoint folder (with policy.json)")
    p.add_argument("out", help="folder to write")
    p.set_defaults(func=cmd_export)

    p = verbs.add_parser("train", help="train a student (resumes a killed run in the same folder)")
    add_config_args(p)
    p.add_argument("--run-dir", default=None, help="run folder (default: OUT_DIR/NAME from the config)")
    p.set_defaults(func=cmd_train)

    bench = verbs.add_parser("bench", help="benchmarks that print figures")
    bench_verbs = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    p = bench_verbs.add_parser("latency", help="predict_action latency and peak memory, distilled vs baseline")
    add_config_args(p)
    p.add_argument("--random-weights", action="store_true", help="build the preset's architecture with random weights")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    p.add_argument("--iters", type=int, default=50, help="timed calls per variant (median reported)")
    p.add_argument("--warmup", type=int, default=3, help="untimed calls first")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.set_defaults(func=cmd_bench)

    p = bench_verbs.add_parser("train-step", help="training step time: baseline vs distilled (cache) vs online teacher")
    add_config_args(p)
    p.add_argument("--steps", type=int, default=30, help="timed steps per variant (median reported)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--no-online-teacher", action="store_true", help="skip the online-teacher variant")
    p.set_defaults(func=cmd_bench_train_step)

    backbone = verbs.add_parser("backbone", help="backbone utilities")
    backbone_verbs = backbone.add_subparsers(dest="backbone", required=True, metavar="ACTION")
    p = backbone_verbs.add_parser("init", help="save a random-weight backbone folder (loadable by from_pretrained)")
    p.add_argument("--family", default="qwen3_vl", help="qwen3_vl, qwen3_5 or internvl")
    p.add_argument("--arch", default="tiny", help="named architecture of that family")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("out", help="folder to write")
    p.set_defaults(func=cmd_backbone_init)

    from harness.data_cli import register as register_data

    register_data(verbs)

    from harness.teachers.cli import register as register_teacher_and_cache

    register_teacher_and_cache(verbs)  # `thaw teacher ...`, `thaw cache ...`

    from harness.eval.cli import register as register_eval

    register_eval(verbs, bench_verbs)  # `thaw eval`, `thaw serve`, `thaw bench eval|policy|serve`

    from harness.env_cli import register as register_env

    register_env(verbs)  # `thaw env libero|robocasa-gr1`

    for entry in sorted(entry_points(group="thaw.commands"), key=lambda e: e.name):
        try:
            register = entry.load()
        except ImportError as exc:  # one broken or missing package must not take every verb down
            print(f"thaw: warning: verbs of '{entry.name}' unavailable ({exc})", file=sys.stderr)
            continue
        register(verbs)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ThawError as exc:
        print(f"thaw: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("thaw: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
