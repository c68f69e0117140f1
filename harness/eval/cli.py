"""`thaw eval`, `thaw serve` and the evaluation benchmarks (`thaw bench eval|policy|serve`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from harness.cli.args import CountsThenOverrides, add_config_args, bench_verbs, load_from_args, positive_int
from harness.errors import ThawError


def _summary(out_dir: Path, run_id: str, seconds: float | None = None) -> str:
    from harness import results

    rows = results.read_episodes(out_dir / run_id)
    by_task: dict[str, list[bool]] = {}
    for r in rows:
        by_task.setdefault(r["task"], []).append(r["success"])
    tasks = ", ".join(f"{t} {100 * sum(v) / len(v):.0f}%" for t, v in by_task.items())
    rate = 100 * sum(r["success"] for r in rows) / max(len(rows), 1)
    speed = f", {60 * len(rows) / seconds:.1f} episodes/min" if seconds else ""
    return f"{run_id}: success {rate:.1f}% over {len(rows)} episodes ({tasks}){speed} -> {out_dir / run_id}"


def _eval_config(args: argparse.Namespace):
    """Without --preset/--config, a training checkpoint is evaluated under its own run's config.yaml
    (so run.json records the config that produced it); anything else starts from the tiny preset."""
    if args.preset is None and args.config_file is None:
        folder = Path(args.checkpoint).resolve()
        found = next((d / "config.yaml" for d in [folder, *folder.parents][:4] if (d / "config.yaml").is_file()), None)
        args = argparse.Namespace(**{**vars(args), "preset": None if found else "tiny",
                                     "config_file": str(found) if found else None})
    return load_from_args(args)


def cmd_eval(args: argparse.Namespace) -> int:
    import time

    from harness.eval.protocol import protocol_runs
    from harness.eval.runner import evaluate

    if args.compare:
        return _cmd_compare(args)
    if args.checkpoint is None:
        raise ThawError("thaw eval needs a CHECKPOINT (or --compare A B for a sequential comparison of two)")
    sequential_only = [flag for flag, value in (("--width", args.width), ("--max-episodes", args.max_episodes),
                                                ("--round", args.round), ("--alpha", args.alpha)) if value is not None]
    if sequential_only:
        raise ThawError(f"{sequential_only[0]} applies to a sequential comparison: thaw eval --compare A B "
                        f"{sequential_only[0]} ...")
    cfg = _eval_config(args)
    out_dir = Path(args.out or Path(cfg.out_dir) / "eval")
    if args.merge:
        from harness.eval.runner import evaluation_base_id
        from harness.eval.shards import merge_shards

        seed, slot = args.seed if args.seed is not None else cfg.eval.seeds[0], args.slot or cfg.eval.device_slots[0]
        base = evaluation_base_id(cfg, args.checkpoint, seed, slot)
        n = cfg.eval.shards
        run_id = merge_shards(out_dir, [f"{base}-shard{i}of{n}" for i in range(n)])
        print(f"merged {n} shards: " + _summary(out_dir, run_id))
        return 0
    if args.protocol:
        runs = protocol_runs(cfg)
    else:
        runs = [(args.seed if args.seed is not None else cfg.eval.seeds[0], args.slot or cfg.eval.device_slots[0])]
    tags = _tags(args)
    for seed, slot in runs:
        t0 = time.perf_counter()
        run_id = evaluate(cfg, args.checkpoint, seed, slot, out_dir, tags=tags, progress=not args.quiet)
        print(_summary(out_dir, run_id, time.perf_counter() - t0))
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from harness.eval.compare import Design, compare, plan, summary

    if args.checkpoint is not None and "=" in args.checkpoint:  # argparse hands the first override to CHECKPOINT
        args = argparse.Namespace(**{**vars(args), "checkpoint": None, "overrides": [args.checkpoint, *args.overrides]})
    if args.checkpoint is not None:
        raise ThawError(f"give either a CHECKPOINT or --compare A B, not both (got {args.checkpoint!r} too)")
    if args.protocol or args.merge:
        raise ThawError("--compare evaluates one eval seed and device slot in rounds: drop --protocol/--merge "
                        "(use --seed and --slot)")
    a, b = args.compare
    cfg = _eval_config(argparse.Namespace(**{**vars(args), "checkpoint": a}))  # A's run config, as thaw eval A
    out_dir = Path(args.out or Path(cfg.out_dir) / "eval")
    design = Design(alpha=0.05 if args.alpha is None else args.alpha, width=args.width,
                    max_episodes=args.max_episodes, round_episodes=args.round,
                    errors_as_failures=args.errors_as_failures)
    seed, slot = args.seed if args.seed is not None else cfg.eval.seeds[0], args.slot or cfg.eval.device_slots[0]
    record = compare(cfg, a, b, seed, slot, out_dir, design, tags=_tags(args), progress=not args.quiet)
    print(summary(record, out_dir / plan(cfg, a, b, seed, slot, design)["name"]))
    return 0


def _tags(args: argparse.Namespace) -> dict[str, str]:
    bad = [t for t in args.tag if "=" not in t or not t.split("=", 1)[0]]
    if bad:
        raise ThawError(f"--tag {bad[0]!r}: expected KEY=VALUE, e.g. --tag robot=franka")
    return dict(t.split("=", 1) for t in args.tag)


def port_number(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number (0 to 65535)") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a port number (0 to 65535)")
    return port


def cmd_serve(args: argparse.Namespace) -> int:
    import logging
    import sys

    from harness.eval.policies import PolicyRunner, resolve_checkpoint
    from harness.eval.runner import resolve_device
    from harness.eval.server import PolicyServer
    from harness.heap import no_collections

    handler = logging.StreamHandler(sys.stdout)  # the server's own one-line events (clients leaving, ...)
    handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
    logging.getLogger("thaw.serve").addHandler(handler)
    logging.getLogger("thaw.serve").setLevel(logging.INFO)
    # the policy and the modules: out of the collector's walks for as long as this process serves
    with no_collections(then_freeze=True):
        runner = PolicyRunner(resolve_checkpoint(args.checkpoint), resolve_device(args.device))
    kind, extra = PolicyServer, {}
    if args.protocol == "vla-eval":  # vla-eval's benchmark clients: one action per observation
        from harness.eval.vla_eval_server import VlaEvalServer

        kind, extra = VlaEvalServer, {"replan_steps": args.replan_steps}
    elif args.replan_steps is not None:
        raise ThawError("--replan-steps applies to --protocol vla-eval (thaw's clients receive the whole chunk)")
    server = kind(runner, args.host, args.port, seed=args.seed, max_batch=args.max_batch,
                  max_wait_ms=args.max_wait_ms, resize_images=not args.no_resize, **extra)
    meta = runner.metadata()
    print(f"serving {args.checkpoint} on ws://{args.host}:{args.port} (chunk {meta['chunk']}, action_dim "
          f"{meta['action_dim']}, views {', '.join(meta['views'])}, image {meta['image_size']}, replan every 1 to "
          f"{meta['chunk']} steps); health: http://{args.host}:{args.port}/healthz",
          flush=True)
    server.serve_forever()
    return 0


def cmd_vla_eval_import(args: argparse.Namespace) -> int:
    from harness.eval.vla_eval_results import import_results

    rec = import_results(args.files, args.results, args.run_id, args.checkpoint_id, args.device_slot)
    print(f"{rec.run_id}: {rec.benchmark}, checkpoint {rec.checkpoint_id}, seed {rec.eval_seed}, slot "
          f"{rec.device_slot}{'' if rec.complete else ' (partial)'} -> {args.results}")
    return 0


def cmd_bench_eval(args: argparse.Namespace) -> int:
    from harness.eval import timing as bench

    cfg = load_from_args(args)
    rows = bench.episodes_per_minute(cfg, args.checkpoint, args.workers, args.render_every_step, args.slots,
                                     args.rounds)
    limit = None if args.no_limits else bench.physical_limits(cfg, args.checkpoint, rows, args.render_every_step)
    mode = ", rendering every step" if args.render_every_step else ""
    print(bench.format_episodes(rows, f"{args.checkpoint}, {cfg.eval.episodes_per_task} episodes/task, "
                                      f"max_steps {cfg.eval.max_steps}{mode}", limit))
    return 0


def _shapes(text: str) -> list[tuple[int, int]]:
    try:
        shapes = [tuple(int(x) for x in item.split("x")) for item in text.split(",")]
    except ValueError:
        shapes = []
    if not shapes or any(len(s) != 2 or min(s) < 1 for s in shapes):
        raise argparse.ArgumentTypeError(f"{text!r}: give WORKERSxSLOTS pairs, e.g. 1x1,2x1,1x2,2x2 (each >= 1)")
    return shapes


def cmd_bench_eval_plan(args: argparse.Namespace) -> int:
    from harness.eval import capacity, timing
    from harness.eval.protocol import protocol_runs
    from harness.sim.cpu_share import available_cores
    from harness.sim.registry import get_benchmark

    cfg = load_from_args(args)
    if args.validate:
        from harness.eval.plan_check import format_validation, validate

        if not args.checkpoint:
            raise ThawError("bench eval-plan --validate: give the checkpoint to evaluate (one that never succeeds, "
                            "e.g. `thaw init --out POLICY`)")
        print(format_validation(validate(cfg, args.checkpoint, args.validate, args.rounds)))
        return 0
    cores = args.cores or available_cores()
    slots = args.slots or cfg.eval.env_slots
    if args.protocol == "config":
        limits = get_benchmark(cfg.data.benchmark).step_limits(cfg.eval.tasks or cfg.data.tasks, cfg.eval.max_steps)
        protocol = capacity.config_protocol(limits, cfg.eval.episodes_per_task, cfg.eval.replan_every,
                                            len(protocol_runs(cfg)), f"{cfg.data.benchmark} (this config)")
    else:
        protocol = capacity.paper_protocol(args.protocol)
    if not (math.isfinite(args.startup_s) and args.startup_s >= 0):
        raise ThawError(f"--startup-s {args.startup_s}: give the seconds a run spends before its first episode (>= 0)")
    if args.env_rates:
        try:
            rates, rates_from = capacity.parse_rates(args.env_rates), "given"
        except ValueError as exc:
            raise ThawError(str(exc)) from None
    else:
        tasks = [t.name for t in get_benchmark(cfg.data.benchmark).resolve_tasks(cfg.eval.tasks or cfg.data.tasks)]
        rates = timing.scene_rates(cfg.data.benchmark, tasks, cfg.data.camera_size, cfg.model.views)
        rates_from = f"measured here on {cfg.data.benchmark}: {', '.join(tasks)}"
    if args.gpu_obs_per_s:
        try:
            supply = capacity.parse_supply(args.gpu_obs_per_s)
        except ValueError as exc:
            raise ThawError(str(exc)) from None
        supply_from, accelerator, overhead = "given for the node's GPU", True, 0.0
    else:
        if not args.checkpoint:
            raise ThawError("bench eval-plan: give a checkpoint to measure the policy's supply on these CPU cores, "
                            "or --gpu-obs-per-s BATCH:OBS_PER_S,... for a GPU node")
        batches = sorted({1, 2, 4, 8, 16} | {min(cores * slots, 32)})
        supply, supply_from, accelerator = timing.cpu_supply(args.checkpoint, batches), \
            f"measured here, {args.checkpoint} on one CPU thread", False
        longest = max(part.max_steps for part in protocol.parts)
        overhead = timing.cpu_call_overhead(args.checkpoint, rates, longest, protocol.replan_every)
    node = capacity.Node(cores, supply, accelerator, args.reserved_cores, args.gpu_label or "",
                         call_overhead_s=overhead)
    prediction = capacity.predict(protocol, node, rates, slots, args.max_batch, args.startup_s)
    print(capacity.format_prediction(prediction, rates, rates_from, supply_from))
    return 0


def _runner(args):
    import torch

    from harness.eval.policies import PolicyRunner, resolve_checkpoint
    from harness.eval.runner import resolve_device

    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    return PolicyRunner(resolve_checkpoint(args.checkpoint), device), device


def cmd_bench_policy(args: argparse.Namespace) -> int:
    from harness.eval import timing as bench

    runner, device = _runner(args)
    print(bench.format_throughput(bench.policy_throughput(runner, args.batch, args.iters), f"{args.checkpoint} on {device}"))
    return 0


def cmd_bench_serve(args: argparse.Namespace) -> int:
    from harness.eval import timing as bench

    runner, device = _runner(args)
    print(bench.format_latency(bench.serve_latency(runner, args.requests), f"{args.checkpoint} on {device}"))
    return 0


def register(verbs) -> None:
    bench = bench_verbs(verbs)
    p = verbs.add_parser("eval", help="roll a checkpoint out on the benchmark; one record per run, one row per episode")
    p.add_argument("checkpoint", nargs="?", default=None,
                   help="policy folder, training run folder, or scripted:expert / scripted:random")
    add_config_args(p, preset_default=None)  # None: the checkpoint's run config.yaml, else tiny
    p.add_argument("--out", default=None, help="results store (default OUT_DIR/eval)")
    p.add_argument("--seed", type=int, default=None, help="eval seed (default: the first of eval.seeds)")
    p.add_argument("--slot", default=None, help="device slot label (default: the first of eval.device_slots)")
    p.add_argument("--protocol", action="store_true", help="run every eval.seeds x eval.device_slots pair here")
    p.add_argument("--merge", action="store_true", help="merge the eval.shards shard runs of this evaluation")
    p.add_argument("--tag", action="append", default=[], metavar="KEY=VALUE", help="label stored in run.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("sequential comparison", "two policies on matched episodes, in rounds, until an "
                                                      "anytime-valid confidence sequence answers")
    g.add_argument("--compare", nargs=2, metavar=("A", "B"), default=None,
                   help="evaluate A and B on the same scenes and noise seeds round by round; stop when the "
                        "confidence sequence for B - A excludes 0, is narrower than --width, or at --max-episodes")
    g.add_argument("--width", type=float, default=None, help="stop once the sequence is at most this many points wide")
    g.add_argument("--max-episodes", type=positive_int, default=None,
                   help="cap: matched episodes per policy (default: eval.episodes_per_task x tasks)")
    g.add_argument("--round", type=positive_int, default=None,
                   help="episodes per task each round (default: about 20 matched episodes a round)")
    g.add_argument("--alpha", type=float, default=None, help="error rate of the sequence (default 0.05)")
    g.add_argument("--errors-as-failures", action="store_true",
                   help="count episodes that ended in an error as failures (default: their pairs leave the sequence)")
    p.set_defaults(func=cmd_eval)

    p = verbs.add_parser("serve", help="serve a policy over websocket + msgpack (handshake, timing, /healthz)")
    p.add_argument("checkpoint", help="policy folder or training run folder")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=port_number, default=8000, help="TCP port, 0 to 65535 (0: any free one)")
    p.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    p.add_argument("--seed", type=int, default=0, help="seeds the flow noise of requests that bring none")
    p.add_argument("--max-batch", type=positive_int, default=16,
                   help="concurrent clients' requests answered in one forward, at most this many (1: one at a time)")
    p.add_argument("--max-wait-ms", type=float, default=0.0,
                   help="wait this long for more requests to join a batch (0: only those already waiting)")
    p.add_argument("--no-resize", action="store_true",
                   help="refuse openpi observations whose images are not the served size (default: resize with "
                        "padding, as openpi's policies do)")
    p.add_argument("--protocol", choices=("thaw", "vla-eval"), default="thaw",
                   help="thaw: the openpi/StarVLA convention (chunks); vla-eval: vla-eval's benchmark protocol "
                        "(one action per observation)")
    p.add_argument("--replan-steps", type=positive_int, default=None,
                   help="vla-eval: actions of each chunk executed before the next inference (default: the chunk)")
    p.set_defaults(func=cmd_serve)

    p = verbs.add_parser("vla-eval", help="vla-eval's results into the results store (serve for it: "
                                          "`thaw serve CKPT --protocol vla-eval`)")
    sub = p.add_subparsers(dest="vla_eval_verb", required=True, metavar="VERB")
    q = sub.add_parser("import", help="one evaluation's vla-eval result files (its shards) -> one eval record")
    q.add_argument("files", nargs="+", help="vla-eval result JSON files of one benchmark and seed")
    q.add_argument("--results", default="results", help="results store (default: results)")
    q.add_argument("--run-id", help="default: vla-eval-<benchmark>-<checkpoint>-seed<seed>-<device>")
    q.add_argument("--checkpoint-id", help="default: the served checkpoint in the result's server_info")
    q.add_argument("--device-slot", help="default: the serving GPU (or CPU) in the result's server_info")
    q.set_defaults(func=cmd_vla_eval_import)

    p = bench.add_parser("eval", help="evaluation episodes/minute against the number of env workers")
    p.add_argument("checkpoint")
    add_config_args(p)
    p.add_argument("--workers", nargs="+", action=CountsThenOverrides, default=[1, 2], help="worker counts, e.g. 1 2 4")
    p.add_argument("--slots", nargs="+", action=CountsThenOverrides, default=None,
                   help="episodes in flight per worker to compare, e.g. 1 2 (default: eval.env_slots)")
    p.add_argument("--rounds", type=positive_int, default=1,
                   help="run every row this many times, the rows taking turns; report medians (default 1)")
    p.add_argument("--render-every-step", action="store_true",
                   help="draw the cameras at every step (the cost before rendering on demand; same episodes)")
    p.add_argument("--no-limits", action="store_true", help="skip measuring the physical limit")
    p.set_defaults(func=cmd_bench_eval)
    p = bench.add_parser("eval-plan", help="client shards, --max-batch and the wall time of a protocol on a node, "
                                           "from measured env demand and policy supply")
    p.add_argument("checkpoint", nargs="?", help="a policy to measure on these CPU cores (not needed with --gpu-obs-per-s)")
    add_config_args(p)
    p.add_argument("--protocol", choices=("config", "libero", "robocasa-gr1"), default="config",
                   help="the paper's LIBERO or RoboCasa-GR1 protocol, or this config's tasks and episodes (default)")
    p.add_argument("--cores", type=positive_int, help="the node's cores (default: this machine's)")
    p.add_argument("--gpu-obs-per-s", metavar="B:OBS,...",
                   help="the policy's measured observations/s at batch sizes on the node's GPU, e.g. 1:150,8:900,32:2400")
    p.add_argument("--gpu-label", help="what the GPU figure is, for the printout (e.g. H100, bf16)")
    p.add_argument("--reserved-cores", type=positive_int, default=1, help="cores a GPU node's policy server keeps (default 1)")
    p.add_argument("--env-rates", metavar="physics=S,render=R,reset=T",
                   help="one core's rates for the benchmark's scenes, given (default: measured here on data.benchmark)")
    p.add_argument("--slots", type=positive_int, help="episodes in flight per shard (default: eval.env_slots)")
    p.add_argument("--max-batch", type=positive_int, help="the largest batch the server may form (default: as needed)")
    p.add_argument("--startup-s", type=float, default=60.0, help="seconds a run spends before its first episode (default 60)")
    p.add_argument("--validate", metavar="WxS,...", type=_shapes,
                   help="instead of a plan: run this config's evaluation here at each W workers x S episodes in "
                        "flight (e.g. 1x1,2x1,1x2,2x2) with CHECKPOINT (one that never succeeds, so every episode "
                        "runs to its limit as the plan assumes) and print the plan's prediction beside each")
    p.add_argument("--rounds", type=positive_int, default=1, help="with --validate: runs of each shape (median)")
    p.set_defaults(func=cmd_bench_eval_plan)
    for name, func, what in (("policy", cmd_bench_policy, "policy observations/s against batch size"),
                             ("serve", cmd_bench_serve, "policy server latency vs in-process")):
        p = bench.add_parser(name, help=what)
        p.add_argument("checkpoint")
        p.add_argument("--device", default="cpu")
        p.add_argument("--threads", type=int, default=None)
        if name == "policy":
            p.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16])
            p.add_argument("--iters", type=positive_int, default=10)
        else:
            p.add_argument("--requests", type=int, default=50)
        p.set_defaults(func=func)


__all__ = ["register"]
