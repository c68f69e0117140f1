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


class EpisodeError(Exception):
    """The episode's policy call failed; its row ends with this end reason and detail."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def _link_errors() -> tuple[type[BaseException], ...]:
    """What a lost or silent server raises in the client: refused or reset sockets, a closed
    websocket, a handshake cut short, no reply in time."""
    from websockets.exceptions import ConnectionClosed, InvalidHandshake

    return (ConnectionClosed, InvalidHandshake, OSError, TimeoutError)


def _identity(meta: dict) -> dict:
    """What must be the same after a reconnect for the actions to be this run's: the policy and the
    hardware and kernels computing it (not, say, the SLURM job a requeued server now runs in)."""
    device = meta.get("device") or {}
    return {**{k: v for k, v in meta.items() if k != "device"},
            "device": {k: device.get(k) for k in ("gpu", "torch", "cuda", "torch_device", "cpu_capability",
                                                   "cpu_limits")}}


class ServedPolicy:
    """`thaw serve`'s policy as the benchmark clients call it (harness.eval.failures): a call the
    server answers with an error, a lost connection or a reply later than `timeout` raises
    EpisodeError("server_error") for that episode and the evaluation goes on; after a lost link or
    a timeout (whose late reply must not be read as the next answer) the next call connects again,
    trying for up to `reconnect_s` seconds. A server that stays gone, or LIMIT failed calls in a
    row, stop the run with one line; its finished episodes are kept for a re-run to resume."""

    def __init__(self, url: str, timeout: float = 60.0, reconnect_s: float = 30.0):
        from harness.eval.failures import FailureStreak

        self.url, self.timeout, self.reconnect_s = url, timeout, reconnect_s
        self.client, self.metadata = None, None
        self._connect()
        self.metadata = self.client.metadata
        self.streak = FailureStreak()

    def _connect(self) -> None:
        import time

        from harness.eval.client import PolicyClient

        deadline = time.monotonic() + self.reconnect_s
        while True:
            try:
                self.client = PolicyClient(self.url, timeout=self.timeout)
                break
            except _link_errors() as exc:
                if time.monotonic() > deadline:
                    what = "is gone" if self.metadata is not None else "does not answer"
                    raise ThawError(f"policy server {self.url} {what} ({exc}) and did not come up within "
                                    f"{self.reconnect_s:g} s; start it (thaw serve) and re-run the same command "
                                    "to resume") from None
                time.sleep(0.5)
        if self.metadata is not None and _identity(self.client.metadata) != _identity(self.metadata):  # another policy answers now: its actions are not this run's
            self.close()
            raise ThawError(f"policy server {self.url} came back serving another policy (its handshake differs); "
                            "re-run against the policy this evaluation started with")

    def infer(self, obs: dict, noise_seed: int | None = None) -> dict:
        from harness.eval.client import PolicyServerError
        from harness.eval.failures import describe

        if self.client is None:
            self._connect()
        try:
            out = self.client.infer(obs, noise_seed=noise_seed)
        except PolicyServerError as exc:
            reason = f"server replied with an error: {exc}"[:300]
        except _link_errors() as exc:
            reason = ("no reply within the timeout" if isinstance(exc, TimeoutError) else "server lost") + \
                f": {describe(exc)}"
            self.close()
        else:
            self.streak.ok()
            return out
        try:
            self.streak.failed(ThawError(reason), "server_error")
        except ThawError as exc:
            raise ThawError(f"policy server {self.url}: {self.streak.limit} calls in a row failed, the last: "
                            f"{exc}; re-run the same command to resume") from None
        raise EpisodeError("server_error", reason)

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except Exception:  # noqa: BLE001 - a link that is already gone
                pass
            self.client = None

    def __enter__(self) -> ServedPolicy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def failed_row(error: EpisodeError, steps: int, calls: int, wall_s: float, digest) -> dict:
    """The episode row of an episode whose policy call failed: no outcome, its end reason."""
    return {"success": False, "steps": steps, "return": None, "wall_s": wall_s, "queries": calls,
            "actions_sha": digest.hexdigest()[:16], "end_reason": error.reason, "end_detail": error.detail}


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
    p.add_argument("--timeout", type=float, default=60.0,
                   help="seconds to wait for each reply; a later one ends its episode as a server error (default 60)")
    p.add_argument("--reconnect-s", type=float, default=30.0,
                   help="after a lost server, seconds to keep trying to connect again (default 30)")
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
