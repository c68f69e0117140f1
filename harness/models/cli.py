"""`thaw init`, `thaw export`, `thaw backbone init` and `thaw bench latency`: policy folders."""

from __future__ import annotations

import argparse

from harness.cli.args import add_config_args, bench_verbs, load_from_args, positive_int, subverbs
from harness.errors import ThawError


def cmd_init(args: argparse.Namespace) -> int:
    import torch

    from harness.models.normalization import write_identity_normalization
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
    from harness.models.export import export_policy

    out = export_policy(args.checkpoint, args.out)
    print(f"exported deployable policy (projector dropped) to {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from harness.models import timing as bench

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
    if args.json:
        from harness.io import atomic_write_json

        atomic_write_json(args.json, {"preset": args.preset, "label": label, "device": args.device,
                                      "variants": results})
        print(f"wrote {args.json}")
    return 0


def cmd_backbone_init(args: argparse.Namespace) -> int:
    from harness.models.backbone import save_random_backbone

    out = save_random_backbone(args.family, args.arch, args.out, image_size=args.image_size, seed=args.seed)
    print(f"wrote random-weight {args.family}/{args.arch} backbone (model + tokenizer) to {out}")
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("init", help="write an untrained policy folder for a preset")
    add_config_args(p)
    p.add_argument("--out", required=True, help="folder to write")
    p.set_defaults(func=cmd_init)

    p = verbs.add_parser("export", help="write the deployable policy of a checkpoint (projector dropped)")
    p.add_argument("checkpoint", help="policy/checkpoint folder (with policy.json)")
    p.add_argument("out", help="folder to write")
    p.set_defaults(func=cmd_export)

    p = bench_verbs(verbs).add_parser(
        "latency", help="predict_action latency and peak memory, distilled vs baseline")
    add_config_args(p)
    p.add_argument("--random-weights", action="store_true", help="build the preset's architecture with random weights")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    p.add_argument("--iters", type=positive_int, default=50, help="timed calls per variant (median reported)")
    p.add_argument("--warmup", type=int, default=3, help="untimed calls first")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--json", default=None, metavar="PATH",
                   help="also write the figures and the kernels that ran, per variant, to this JSON file")
    p.set_defaults(func=cmd_bench)

    p = subverbs(verbs, "backbone", "backbone utilities").add_parser(
        "init", help="save a random-weight backbone folder (loadable by from_pretrained)")
    p.add_argument("--family", default="qwen3_vl", help="qwen3_vl, qwen3_5 or internvl")
    p.add_argument("--arch", default="tiny", help="named architecture of that family")
    p.add_argument("--image-size", type=positive_int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("out", help="folder to write")
    p.set_defaults(func=cmd_backbone_init)
