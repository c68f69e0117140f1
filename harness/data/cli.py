"""`thaw data ...`: generate demonstrations, check experts, inspect and benchmark datasets."""

from __future__ import annotations

import argparse

from harness.cli.args import nonnegative_int, positive_int


def _config(args):
    from harness.cli.args import load_from_args

    return load_from_args(args)


def _tasks(text: str | None) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip()) if text else ()


def cmd_generate(args: argparse.Namespace) -> int:
    from harness.data.generate import GenerateSpec, generate

    cfg = _config(args)
    spec = GenerateSpec.from_config(cfg, _tasks(args.tasks), args.episodes, args.seed, args.kind, args.max_steps)
    out = args.out or cfg.data.dataset or f"data/{cfg.data.benchmark}"
    workers = args.workers or cfg.data.workers
    s = generate(out, spec, workers=workers)
    if s["already_complete"]:
        print(f"{out}: already complete ({len(spec.tasks)} tasks x {spec.episodes_per_task} episodes); nothing to do")
        return 0
    rate = f", {s['demos_per_min']:.1f} demos/min with {workers} worker(s)" if s["demos_per_min"] else ""
    print(f"wrote {out}: {len(spec.tasks)} tasks x {spec.episodes_per_task} episodes "
          f"({s['episodes']} generated now, {s['seconds']:.1f} s{rate})")
    return 0


def cmd_experts(args: argparse.Namespace) -> int:
    from harness.data.timing import expert_success

    rows = expert_success(_tasks(args.tasks), args.episodes, args.seed, cameras=args.cameras, benchmark=args.benchmark)
    print(f"{'task':<16} {'success':>9} {'rate':>7} {'mean steps':>11} {'limit':>6}")
    for r in rows:
        print(f"{r['task']:<16} {r['successes']:>4}/{r['episodes']:<4} {r['rate']:>7.1%} {r['mean_steps']:>11.1f} "
              f"{r['max_steps']:>6}")
    return 0 if all(r["rate"] >= args.min_rate for r in rows) else 1


def cmd_show(args: argparse.Namespace) -> int:
    from harness.data.dataset import parse_camera_map
    from harness.data.lerobot_read import LeRobotDataset
    from harness.data.show import save_strip

    ds = LeRobotDataset(args.dataset)
    views = _tasks(args.views)
    out = args.out or f"{ds.root.name}-episode{args.episode}.png"
    path = save_strip(ds, out, episode=args.episode, frames=args.frames, views=views,
                      camera_map=parse_camera_map(_tasks(args.camera_keys)))
    print(ds.describe())
    print(f"wrote {path}")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from harness.data.lerobot_read import LeRobotDataset

    ds = LeRobotDataset(args.dataset)
    print(ds.describe())
    for i, text in sorted(ds.tasks.items()):
        print(f"  task {i}: {text}")
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from harness.data.upgrade import upgrade_stats

    out = upgrade_stats(args.dataset)
    print(f"{args.dataset}: statistics of {len(out['features'])} features over {out['episodes']} episodes written "
          f"(meta/episodes stats/* columns, meta/stats.json)")
    if out["fingerprint_before"] != out["fingerprint_after"]:
        print(f"dataset fingerprint {out['fingerprint_before']} -> {out['fingerprint_after']}: teacher caches built "
              f"on the old one must be rebuilt (`thaw cache build`)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from harness.data.generate import GenerateSpec
    from harness.data.timing import demos_per_minute, env_steps_per_second, format_demos, physical_limits

    cfg = _config(args)
    tasks = _tasks(args.tasks)
    for r in env_steps_per_second(tasks, args.steps, cfg.data.camera_size, cfg.data.benchmark):
        print(f"env steps/s ({cfg.data.benchmark}, cameras at {cfg.data.camera_size}px)  {r['task']:<16} "
              f"{r['steps_per_s']:6.1f}")
    spec = GenerateSpec.from_config(cfg, tasks, args.episodes)
    rows = demos_per_minute(spec, [int(w) for w in args.workers.split(",")])
    print(format_demos(rows, None if args.no_limits else physical_limits(spec, rows)))
    return 0


def cmd_bench_integrity(args) -> int:
    from harness.data.integrity_timing import integrity_costs

    for line in integrity_costs(args.mb, args.episodes, args.frames, args.size, args.folder):
        print(line)
    return 0


def register(verbs) -> None:
    from harness.cli.args import add_config_args

    data = verbs.add_parser("data", help="demonstrations and datasets (tabletop-mini suite, LeRobot format)")
    sub = data.add_subparsers(dest="data", required=True, metavar="ACTION")

    p = sub.add_parser("generate", help="collect scripted demonstrations into a LeRobot v3.0 dataset (resumable)")
    add_config_args(p)
    p.add_argument("--out", help="dataset folder (default: data.dataset or data/<benchmark>)")
    p.add_argument("--tasks", help="comma-separated task names (default: data.tasks, else all)")
    p.add_argument("--episodes", type=positive_int, help="episodes per task (default: data.episodes_per_task)")
    p.add_argument("--workers", type=int, help="simulator processes (default: data.workers)")
    p.add_argument("--seed", type=nonnegative_int, help="generation seed (default: data.seed)")
    p.add_argument("--kind", choices=("demos", "play"), default="demos",
                   help="demos: successful expert demonstrations; play: noisy expert rollouts kept whatever "
                        "their outcome, e.g. a corpus for a world-model teacher (default demos)")
    p.add_argument("--max-steps", type=positive_int, help="step cap per episode (default: the task's limit)")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("experts", help="print each scripted expert's success rate over seeded episodes")
    p.add_argument("--tasks", help="comma-separated task names (default: all)")
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--cameras", action="store_true", help="render cameras too (same physics, slower)")
    p.add_argument("--benchmark", default="tabletop-mini", help="simulated suite: tabletop-mini or gr1-tabletop")
    p.add_argument("--min-rate", type=float, default=0.95, help="exit 1 if any task is below this rate")
    p.set_defaults(func=cmd_experts)

    p = sub.add_parser("show", help="write a PNG strip of one episode's camera views")
    p.add_argument("dataset", help="LeRobot dataset folder")
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--frames", type=positive_int, default=8, help="frames sampled across the episode")
    p.add_argument("--views", help="comma-separated camera names (default: all cameras)")
    p.add_argument("--camera-keys", help="VIEW=CAMERA pairs, comma-separated")
    p.add_argument("--out", help="PNG path (default: <dataset>-episode<N>.png)")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("info", help="print a dataset's version, size, cameras, dims and tasks")
    p.add_argument("dataset", help="LeRobot dataset folder")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("stats", help="add LeRobot's per-episode and camera statistics to a v3.0 dataset, in place "
                                     "(what lerobot-train and lerobot-edit-dataset read)")
    p.add_argument("dataset", help="LeRobot v3.0 dataset folder")
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("bench", help="print env steps/s, demos/min per worker count and their physical limit")
    add_config_args(p)
    p.add_argument("--tasks", help="comma-separated task names (default: all)")
    p.add_argument("--steps", type=int, default=200, help="timed env steps per task")
    p.add_argument("--episodes", type=positive_int, default=4, help="episodes per task for the demos/min runs")
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    p.add_argument("--no-limits", action="store_true", help="skip measuring the physical limit")
    p.set_defaults(func=cmd_bench)

    from harness.cli.args import bench_verbs

    p = bench_verbs(verbs).add_parser(
        "integrity", help="what verifying files against their digests adds to a dataset open and a pass over the data")
    p.add_argument("--mb", type=positive_int, default=256, help="size of the file hashed for the throughput")
    p.add_argument("--episodes", type=positive_int, default=40)
    p.add_argument("--frames", type=positive_int, default=120, help="frames per episode")
    p.add_argument("--size", type=positive_int, default=128, help="camera frame size in pixels")
    p.add_argument("--folder", help="where to write the files (default: the temp folder)")
    p.set_defaults(func=cmd_bench_integrity)
