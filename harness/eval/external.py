"""Evaluations whose simulator lives in another Python environment (LIBERO, RoboCasa-GR1).

The checkpoint is served from this process (harness.eval.server) and the benchmark's client runs
as a subprocess in its own environment, writing the run folder `thaw eval` writes. So `thaw eval`,
EvalJob, the seeds x device-slots protocol, sweeps and the analysis treat these benchmarks like
every other one; only the rollouts happen elsewhere.

`eval.tasks` selects what runs: LIBERO suites ("libero_goal") or single tasks ("libero_goal/7",
"libero_goal/turn_on_the_stove"); RoboCasa-GR1 task names. Empty: the whole benchmark.

Parallelism follows the in-process rules (harness.eval.shards): `eval.shard`/`eval.shards` pick the
slice of the (task, episode) list this job runs (one job of an array), and `eval.workers` = N >= 2
starts N client processes against the one server, each with a disjoint piece of that slice, in
folders under `<run>/clients/`; when all are complete they merge into the job's run folder. A
killed run resumes each piece where it stopped.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from harness import results
from harness import venvs as benchenv
from harness.benchmarks import records as benchmarks
from harness.config_schema import RunConfig
from harness.errors import ThawError
from harness.eval.shards import merge_shards, shard_run_id, sub_slice
from harness.heap import no_collections, thaw

CLIENTS_DIR = "clients"  # inside the run folder: the client pieces, invisible to the results store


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


def client_env(clients: int = 1) -> dict[str, str]:
    """A client's environment: ours, less an empty CUDA_VISIBLE_DEVICES (what submitit's local jobs
    without GPUs set), which robosuite's EGL renderer would parse as a device list and fail on, and
    with its share of this job's cores for every thread pool (harness.sim.cpu_share): Mesa's
    llvmpipe and the BLAS pools otherwise size themselves to the whole machine in every client."""
    from harness.sim import cpu_share

    env = dict(os.environ)
    if env.get("CUDA_VISIBLE_DEVICES", None) == "":
        del env["CUDA_VISIBLE_DEVICES"]
    env.update(cpu_share.thread_env(cpu_share.threads_per_process(clients)))
    return env


def selection_args(cfg: RunConfig) -> list[str]:
    """eval.tasks as the client's --suites / --tasks arguments."""
    tasks = list(cfg.eval.tasks)
    if not tasks:
        return []
    if cfg.data.benchmark == "robocasa-gr1":
        return ["--tasks", ",".join(tasks)]
    from harness.benchmarks import libero as registry

    suites = [registry.get_suite(t.split("/", 1)[0]).name for t in tasks]
    whole = [t for t in tasks if "/" not in t]
    if whole and len(whole) != len(tasks):
        raise ThawError("eval.tasks for libero names either whole suites or suite/task entries, not both")
    out = ["--suites", ",".join(dict.fromkeys(suites))]
    return out if whole else [*out, "--tasks", ",".join(tasks)]


def recorded_config(cfg: RunConfig, meta: dict[str, Any]) -> dict[str, Any]:
    """The config an eval run records: the evaluation's, except that an imported (released) checkpoint's
    model section is its own policy.json's, since its architecture is what it is whichever preset
    framed the evaluation (Table II's dagger row selects on model.backbone.family)."""
    from harness.config import config_to_dict

    config = config_to_dict(cfg)
    if meta.get("source") == "released" and meta.get("model"):
        config["model"] = meta["model"]
    return config


def client_command(cfg: RunConfig, python: Path, url: str, checkpoint_id: str, eval_seed: int, device_slot: str,
                   out_dir: Path, run_id: str, tags: dict[str, Any], shard: tuple[int, int] = (0, 1),
                   source: str = "trained") -> list[str]:
    """The client's command line; `url` may be filled in later (it is the argument after --url);
    `shard` (k, K): the client runs items[k::K] of the (task, episode) list; `source`: the checkpoint's
    provenance the client records ("released" for an imported published checkpoint)."""
    e = cfg.eval
    cmd = [str(python), "-m", benchmarks.get(cfg.data.benchmark).client, "--url", url, "--out", str(out_dir),
           "--checkpoint-id", checkpoint_id, "--episodes", str(e.episodes_per_task), "--seed", str(eval_seed),
           "--slot", device_slot, "--replan", str(e.replan_every), "--run-id", run_id,
           "--shard", f"{shard[0]}/{shard[1]}", *selection_args(cfg)]
    if source != "trained":  # the client's default; trained runs keep their command line
        cmd += ["--checkpoint-source", source]
    if e.max_steps is not None:
        if cfg.data.benchmark == "libero":
            raise ThawError("eval.max_steps does not apply to libero: each suite has its fixed step limit")
        cmd += ["--max-steps", str(e.max_steps)]
    for key, value in tags.items():
        cmd += ["--tag", f"{key}={json.dumps(value)}"]
    return cmd


def client_pieces(cfg: RunConfig, out_dir: Path, run_id: str) -> list[tuple[Path, str, tuple[int, int]]]:
    """(results root, run id, slice) of each client process this job starts: one client writes the
    job's run folder itself; eval.workers = N >= 2 clients each write piece j of N of the job's
    slice (eval.shard of eval.shards) under the run folder, merged into it afterwards."""
    e = cfg.eval
    n = max(e.workers, 1)
    if n == 1:
        return [(out_dir, run_id, (e.shard, e.shards))]
    pieces = results.run_dir(out_dir, run_id) / CLIENTS_DIR
    return [(pieces, shard_run_id(run_id, j, n), sub_slice((e.shard, e.shards), j, n)) for j in range(n)]


def run_clients(cmds: list[list[str]], benchmark: str, poll_s: float = 0.2) -> None:
    """Run the client commands at once and wait for all. The first to fail stops the others (what
    they finished is on disk, so a re-run resumes) and is reported by its own `error:` line."""
    from harness.sim import cpu_share

    procs: list[tuple[subprocess.Popen, Any]] = []
    failed = None
    # like env workers, clients that outnumber the cores beside this process (the policy's server,
    # which every one of them waits on) run nicer than it; set from here as each one starts (a
    # preexec hook is not safe with the server's threads running)
    niceness = cpu_share.worker_niceness(len(cmds))
    client_priority = os.getpriority(os.PRIO_PROCESS, 0) + niceness
    try:
        for cmd in cmds:
            err = tempfile.TemporaryFile("w+")  # a file, not a pipe: nobody has to drain it while all run
            proc = subprocess.Popen(cmd, stderr=err, text=True, env=client_env(len(cmds)))
            procs.append((proc, err))
            if niceness:
                os.setpriority(os.PRIO_PROCESS, proc.pid, client_priority)
        running = dict(enumerate(procs))
        while running and failed is None:
            time.sleep(poll_s)
            for j, (proc, err) in list(running.items()):
                if proc.poll() is not None:
                    del running[j]
                    if proc.returncode != 0:
                        err.seek(0)
                        failed = (j, proc.returncode, err.read())
                        break
    finally:
        for proc, err in procs:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            err.close()
    if failed is not None:
        j, code, stderr = failed
        errors = [line for line in stderr.splitlines() if line.startswith("error: ")]
        detail = errors[-1][len("error: "):] if errors else "\n".join(stderr.splitlines()[-20:])
        which = f"client {j} of {len(cmds)}" if len(cmds) > 1 else "client"
        raise ThawError(f"{benchmark} {which} failed (exit {code}): {detail}")


def evaluate_external(cfg: RunConfig, meta: dict[str, Any], device: str, eval_seed: int, device_slot: str,
                      out_dir: Path, run_id: str, tags: dict[str, Any]) -> str:
    """Serve the checkpoint, run the benchmark's client(s) against it, -> the run id written
    (`run_id`: the job's slice of the evaluation, harness.eval.shards.shard_run_id)."""
    from harness.eval.policies import PolicyRunner
    from harness.eval.server import PolicyServer

    if cfg.eval.perturbation != "none":
        raise ThawError(f"{cfg.data.benchmark} runs in its own client: eval.perturbation applies to the "
                        "in-process benchmarks only")
    check_interface(meta, cfg.data.benchmark)
    # every argument is checked before the weights are loaded; only the server's port comes later
    python = client_python(cfg)
    pieces = client_pieces(cfg, out_dir, run_id)
    cmds = [client_command(cfg, python, "", meta["id"], eval_seed, device_slot, root, rid, tags, shard=piece,
                           source=meta.get("source", "trained")) for root, rid, piece in pieces]
    # the client records the served metadata's config as its run's: the evaluated checkpoint's config
    # the client shards' requests are answered in batches, as in-process workers' are
    try:
        # the policy and the modules: out of the collector's walks until the clients are done
        with no_collections(then_freeze=True):
            runner = PolicyRunner(meta["folder"], device)
        server = PolicyServer(runner, "127.0.0.1", 0, metadata={"config": recorded_config(cfg, meta)},
                              max_batch=cfg.eval.max_batch,
                              max_wait_ms=cfg.eval.max_wait_ms if len(pieces) > 1 else 0.0)
        port = server.start_in_thread()
        for cmd in cmds:
            cmd[cmd.index("--url") + 1] = f"ws://127.0.0.1:{port}"
        try:
            run_clients(cmds, cfg.data.benchmark)  # progress: the clients print to our stdout
        finally:
            server.stop()
    finally:
        thaw()
    clients = results.run_dir(out_dir, run_id) / CLIENTS_DIR
    if len(pieces) > 1:
        merge_shards(clients, [rid for _, rid, _ in pieces], into=out_dir)
    shutil.rmtree(clients, ignore_errors=True)  # merged (or left from a run with other workers)
    return run_id
