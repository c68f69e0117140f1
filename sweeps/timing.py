"""Benchmark (not a test): what planning and launching a large grid costs.

`thaw sweep bench-plan --cells 100 1000 10000` crosses four axes of a tiny-preset spec into N cells
(2 seeds x 2 slots each), then times: spec parse, cell expansion + config validation + ids,
graph building, manifest writing (atomic), manifest reading + node states (what `status` and a
re-`launch` pay), and the launch's bookkeeping on the slurm profile: the sbatch calls it makes
(one array per stage and role, lined up with its parents' arrays and cut below MaxArraySize),
three journal lines per call (intent, ids, release), one manifest write at the end. sbatch itself is not called: its cost is the cluster's.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from sweeps.cells import plan_cells
from sweeps.graph import STANDIN_TARGETS, build_graph, job_log_folder, sweep_paths
from sweeps.manifest import (
    journal_path,
    new_manifest,
    nodes,
    read_manifest,
    record_intent,
    record_jobs,
    record_released,
    write_manifest,
)
from sweeps.profiles import load_profile
from sweeps.slurm import RANK, batches
from sweeps.spec import parse_spec
from sweeps.state import node_states


def synthetic_spec(cells: int) -> dict:
    side = max(2, round(cells ** 0.25))
    a = max(1, math.ceil(cells / side ** 3))
    return {"name": f"bench-{cells}", "base": "tiny", "set": {"align.teacher": "cosmos3-nano"},
            "axes": {"train.lr": [1e-4 * (1 + i) for i in range(side)], "train.seed": list(range(side)),
                     "align.weight": [0.1 * (1 + i) for i in range(side)], "train.steps": [100 + i for i in range(a)]},
            "protocol": {"seeds": [0, 1], "device_slots": ["a100", "rtx5090"]},
            "teachers": {"cosmos3-nano": {"weights": "weights/tiny-cosmos3-nano"}}}


def launch_bookkeeping(manifest: dict, path: Path, max_array_size: int) -> tuple[int, int, int, float]:
    """(sbatch calls, largest array, journal bytes, seconds) of submitting every node: the calls
    `sweeps.slurm.submit` makes (stage by stage, arrays lined up with their parents' arrays), their
    journal lines and the one manifest write, with made-up job ids in place of sbatch's."""
    t0 = time.perf_counter()
    calls = largest = 0
    todo = nodes(manifest)  # as sweeps.slurm.submit reads them: once
    folder = str(job_log_folder(path.parent.parent, manifest["sweep"]))
    states = {n.key: {"state": "not-submitted", "job_id": None, "log": None} for n in todo}
    for stage in RANK:
        for batch in batches([n for n in todo if n.stage == stage], states, max_array_size - 1):
            calls += 1
            largest = max(largest, len(batch.members))
            token = f"t{calls}"
            record_intent(path, manifest, token, f"thaw-bench-{token}", folder, [n.key for n in batch.members])
            records = {n.key: {"backend": "slurm", "job_id": f"{calls}_{i}", "folder": folder,
                               "submitted": time.time(), "attempt": 1} for i, n in enumerate(batch.members)}
            for key, rec in records.items():
                states[key] = {"state": "pending", "job_id": rec["job_id"], "log": None}
            manifest["jobs"].update(records)
            record_jobs(path, records, token, manifest)
            record_released(path, manifest, token)
    size = journal_path(path).stat().st_size
    write_manifest(path, manifest)
    return calls, largest, size, time.perf_counter() - t0


def bench_plan(cells: int = 10_000, root: str | None = None) -> str:
    root_dir = Path(root) if root else Path(tempfile.mkdtemp(prefix="thaw-bench-plan-"))
    t = [time.perf_counter()]
    spec = parse_spec(synthetic_spec(cells), "<bench>")
    t.append(time.perf_counter())
    planned = plan_cells(spec)
    t.append(time.perf_counter())
    graph = build_graph(spec, planned, load_profile("local"), root_dir, STANDIN_TARGETS)
    t.append(time.perf_counter())
    manifest = new_manifest(spec, planned, load_profile("local"), graph)
    path = sweep_paths(root_dir, spec.name)["manifest"]
    write_manifest(path, manifest)
    planned_size = path.stat().st_size
    t.append(time.perf_counter())
    states = node_states(read_manifest(path), root_dir)
    t.append(time.perf_counter())
    slurm = load_profile("slurm")
    calls, largest, journal, launch_s = launch_bookkeeping(manifest, path, slurm.max_array_size)
    d = [b - a for a, b in zip(t, t[1:], strict=False)]
    lines = [f"plan + manifest for {len(planned):,} cells ({len(graph.nodes):,} jobs: "
             f"{sum(n.stage == 'eval' for n in graph.nodes.values()):,} eval) on this machine:",
             f"  parse spec            {d[0] * 1e3:9.1f} ms",
             f"  cells (validate, id)  {d[1]:9.2f} s   ({d[1] / len(planned) * 1e6:.0f} us/cell)",
             f"  graph                 {d[2]:9.2f} s",
             f"  write manifest        {d[3]:9.2f} s   ({planned_size / 1e6:.1f} MB, atomic)",
             f"  read + node states    {d[4]:9.2f} s   ({len(states):,} nodes)",
             f"  launch bookkeeping    {launch_s:9.2f} s   ({calls:,} sbatch calls, largest array {largest:,} "
             f"< MaxArraySize {slurm.max_array_size:,}; journal {journal / 1e6:.1f} MB, 1 manifest write: "
             f"{path.stat().st_size / 1e6:.1f} MB with the jobs)",
             f"  planning              {sum(d[:4]):9.2f} s   (spec to manifest on disk)",
             f"  total                 {sum(d) + launch_s:9.2f} s"]
    return "\n".join(lines)
