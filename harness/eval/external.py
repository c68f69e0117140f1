"""Evaluations whose simulator lives in another Python environment (LIBERO, RoboCasa-GR1).

The checkpoint is served from this process (harness.eval.server) and the benchmark's client runs
as a subprocess in its own environment, writing the run folder `thaw eval` writes. So `thaw eval`,
EvalJob, the seeds x device-slots protocol, sweeps and the analysis treat these benchmarks like
every other one; only the rollouts happen elsewhere.

`eval.tasks` selects what runs: LIBERO suites ("libero_goal") or single tasks ("libero_goal/7",
"libero_goal/turn_on_the_stove"); RoboCasa-GR1 task names. Empty: the whole benchmark.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from harness import benchenv, benchmarks
from harness.config_schema import RunConfig
from harness.errors import ThawError


def is_external(benchmark: str) -> bool:
    return benchmark in benchmarks.RECORDS and benchmarks.RECORDS[benchmark].external


def external_names() -> list[str]:
    return [name for name, record in benchmarks.RECORDS.items() if record.external]


def default_client_python(benchmark: str) -> Path:
    """The python of the environment `thaw env <benchmark>` makes by default."""
    return benchenv.env_python(importlib.import_module(benchmarks.get(benchmark).setup).DEFAULT_ENV)


def client_python(cfg: RunConfig) -> Path:
    bench = benchmarks.get(cfg.data.benchmark)
    python = Path(cfg.eval.client_python) if cfg.eval.client_python else default_client_python(bench.name)
    if not python.exists():
        raise ThawError(f"no {bench.name} environment at {python}: create it with `thaw env {bench.name}` "
                        "or point eval.client_python at the python of one")
    return python


def check_interface(meta: dict[str, Any], benchmark: str) -> None:
    """The checkpoint's state/action sizes and views are the benchmark's (before anything starts)."""
    reg = benchmarks.get(benchmark)
    if meta["kind"] != "model":
        raise ThawError(f"{benchmark} evaluates trained checkpoints through its client; "
                        f"'{meta['path']}' is a scripted policy of the in-process benchmarks")
    for what, have, want in (("action", meta["action_dim"], reg.action_dim), ("state", meta["state_dim"], reg.state_dim)):
        if have != want:
            raise ThawError(f"checkpoint {meta['path']} has a {have}-dim {what} but {benchmark} uses {want}-dim")
    if any(v not in reg.views for v in meta["views"]):
        raise ThawError(f"checkpoint {meta['path']} views {list(meta['views'])} do not fit {benchmark}'s "
                        f"{list(reg.views)}")


def client_env() -> dict[str, str]:
    """The client's environment: ours, less an empty CUDA_VISIBLE_DEVICES (what submitit's local jobs
    without GPUs set), which robosuite's EGL renderer would parse as a device list and fail on."""
    env = dict(os.environ)
    if env.get("CUDA_VISIBLE_DEVICES", None) == "":
        del env["CUDA_VISIBLE_DEVICES"]
    return env


def selection_args(cfg: RunConfig) -> list[str]:
    """eval.tasks as the client's --suites / --tasks arguments."""
    tasks = list(cfg.eval.tasks)
    if not tasks:
        return []
    if cfg.data.benchmark == "robocasa-gr1":
        return ["--tasks", ",".join(tasks)]
    from harness.libero import registry

    suites = [registry.get_suite(t.split("/", 1)[0]).name for t in tasks]
    whole = [t for t in tasks if "/" not in t]
    if whole and len(whole) != len(tasks):
        raise ThawError("eval.tasks for libero names either whole suites or suite/task entries, not both")
    out = ["--suites", ",".join(dict.fromkeys(suites))]
    return out if whole else [*out, "--tasks", ",".join(tasks)]


def client_command(cfg: RunConfig, python: Path, url: str, checkpoint_id: str, eval_seed: int, device_slot: str,
                   out_dir: Path, run_id: str, tags: dict[str, Any]) -> list[str]:
    """The client's command line; `url` may be filled in later (it is the argument after --url)."""
    e = cfg.eval
    cmd = [str(python), "-m", benchmarks.get(cfg.data.benchmark).client, "--url", url, "--out", str(out_dir),
           "--checkpoint-id", checkpoint_id, "--episodes", str(e.episodes_per_task), "--seed", str(eval_seed),
           "--slot", device_slot, "--replan", str(e.replan_every), "--run-id", run_id, *selection_args(cfg)]
    if e.max_steps is not None:
        if cfg.data.benchmark == "libero":
            raise ThawError("eval.max_steps does not apply to libero: each suite has its fixed step limit")
        cmd += ["--max-steps", str(e.max_steps)]
    for key, value in tags.items():
        cmd += ["--tag", f"{key}={json.dumps(value)}"]
    return cmd


def evaluate_external(cfg: RunConfig, meta: dict[str, Any], device: str, eval_seed: int, device_slot: str,
                      out_dir: Path, run_id: str, tags: dict[str, Any]) -> str:
    """Serve the checkpoint, run the benchmark's client against it, -> the run id it wrote."""
    from harness.eval.policies import PolicyRunner
    from harness.eval.server import PolicyServer

    if cfg.eval.perturbation != "none" or cfg.eval.shards != 1 or cfg.eval.workers:
        raise ThawError(f"{cfg.data.benchmark} runs in its own client: eval.perturbation, eval.shards and "
                        "eval.workers apply to the in-process benchmarks only")
    check_interface(meta, cfg.data.benchmark)
    # every argument is checked before the weights are loaded; only the server's port comes later
    cmd = client_command(cfg, client_python(cfg), "", meta["id"], eval_seed, device_slot, out_dir, run_id, tags)
    server = PolicyServer(PolicyRunner(meta["folder"], device), "127.0.0.1", 0)
    port = server.start_in_thread()
    cmd[cmd.index("--url") + 1] = f"ws://127.0.0.1:{port}"
    try:
        out = subprocess.run(cmd, stderr=subprocess.PIPE, text=True, env=client_env())  # progress: our stdout
    finally:
        server.stop()
    if out.returncode != 0:
        errors = [line for line in out.stderr.splitlines() if line.startswith("error: ")]
        detail = errors[-1][len("error: "):] if errors else "\n".join(out.stderr.splitlines()[-20:])
        raise ThawError(f"{cfg.data.benchmark} client failed (exit {out.returncode}): {detail}")
    return run_id
