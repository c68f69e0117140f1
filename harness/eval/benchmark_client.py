"""What the benchmark clients share: the LIBERO and RoboCasa-GR1 clients run in their benchmark's
own environment and ask `thaw serve` for actions, and both write their run folder the way
`thaw eval` does (harness.eval.records).

Only the standard library, numpy and harness modules of the same weight are imported here,
because these clients run where the harness's own dependencies are not installed.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
from collections.abc import Callable
from pathlib import Path

from harness.errors import ThawError
from harness.eval.fingerprint import node_name


def _tag(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--tag {text!r}: expected KEY=VALUE")
    key, value = text.split("=", 1)
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def add_arguments(p: argparse.ArgumentParser, episodes: int, replan: int) -> None:
    p.add_argument("--url", default="ws://127.0.0.1:8000")
    p.add_argument("--out", required=True, help="results store root")
    p.add_argument("--checkpoint-id", required=True)
    p.add_argument("--checkpoint-source", default="trained", choices=("trained", "released"),
                   help="recorded as checkpoint.source: released for a published checkpoint (Table II's dagger row)")
    p.add_argument("--episodes", type=int, default=episodes, help=f"per task (default {episodes})")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (policy sampling)")
    p.add_argument("--slot", default="local", help="device slot recorded with the run")
    p.add_argument("--replan", type=int, default=replan, help=f"actions executed per policy call (default {replan})")
    p.add_argument("--run-id", help="results folder name (default: derived from the arguments, so a re-run resumes)")
    p.add_argument("--tag", action="append", default=[], type=_tag,
                   help="KEY=VALUE recorded with the run (repeatable; VALUE is read as JSON when it parses)")
    p.add_argument("--shard", default="0/1", metavar="K/N",
                   help="run slice K of N of the (task, episode) list (harness.eval.shards; default 0/1: all)")


def check_counts(args: argparse.Namespace) -> None:
    if args.episodes < 1 or args.replan < 1:
        raise ThawError("--episodes and --replan must be >= 1")
    shard(args)


def shard(args: argparse.Namespace) -> tuple[int, int]:
    """--shard K/N as (K, N)."""
    k, _, n = str(args.shard).partition("/")
    if not (k.isdigit() and n.isdigit() and int(k) < int(n)):
        raise ThawError(f"--shard {args.shard!r}: expected K/N with 0 <= K < N, e.g. 0/2")
    return int(k), int(n)


def take_shard(args: argparse.Namespace, items: list) -> list:
    """This client's items of the canonical list: the same round-robin slice in-process shards run."""
    from harness.eval.episodes import shard_items

    return shard_items(items, *shard(args))


def is_complete(args: argparse.Namespace, run_id: str) -> bool:
    from harness import results
    from harness.eval import records

    return records.is_complete(results.run_dir(Path(args.out), run_id))


def _version(package: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None


def open_run(args: argparse.Namespace, run_id: str, benchmark: str, client: str, meta: dict, spec: dict,
             **device: object):
    """Create or reopen the run folder -> (its EvalRecord, the (task, episode) keys already finished)."""
    from harness import results
    from harness.eval import records

    run = results.RunRecord(run_id, "eval", config=meta.get("config", {}), tags={"benchmark": benchmark,
                            **dict(args.tag)}, checkpoint={"id": args.checkpoint_id, "source": args.checkpoint_source})
    # the device: the serving process's fingerprint (the GPU, torch and the kernels that computed the
    # actions), then this process's own fields (the simulator renders here, with its own MuJoCo)
    here = {"client": client, "host": socket.gethostname(), "node": node_name(), "mujoco": _version("mujoco"),
            "mujoco_gl": os.environ.get("MUJOCO_GL")}
    record = results.EvalRecord(run_id, args.checkpoint_id, benchmark, args.seed, args.slot,
                                device={**meta.get("device", {}), **here, **device},
                                episodes_per_task=args.episodes, replan_every=args.replan, complete=False)
    return record, records.open_run(Path(args.out), run, record, spec)


def run_cli(evaluate: Callable[[argparse.Namespace], str], p: argparse.ArgumentParser, argv) -> int:
    """Parse, evaluate, print the run id; a user's mistake is one line on stderr and exit code 2."""
    args = p.parse_args(argv)
    try:
        print(evaluate(args))
    except ThawError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
