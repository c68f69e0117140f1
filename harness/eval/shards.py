"""Merging episode shards: separate jobs ran deterministic slices; one record joins them.

The merged folder is the base run id (the id an unsharded run of the same spec has), so a
merged evaluation and an unsharded one are interchangeable to everything downstream. A missing
or unfinished shard is named, so only that shard is re-run.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict
from pathlib import Path

from harness import results
from harness.errors import ThawError
from harness.eval import records
from harness.eval.episodes import episode_list
from harness.io import atomic_write_json

SHARD = re.compile(r"^(?P<base>.+)-shard(?P<i>\d+)of(?P<n>\d+)$")


def merge_shards(out_dir: str | Path, shard_run_ids: list[str]) -> str:
    out_dir = Path(out_dir)
    parsed = [SHARD.match(r) for r in shard_run_ids]
    if not parsed or not all(parsed):
        raise ThawError(f"not shard run ids (BASE-shardIofN): {[r for r, m in zip(shard_run_ids, parsed, strict=True) if not m]}")
    bases, counts = {m["base"] for m in parsed}, {int(m["n"]) for m in parsed}
    if len(bases) != 1 or len(counts) != 1:
        raise ThawError(f"shards of different evaluations cannot be merged: {sorted(bases)}")
    base, n = bases.pop(), counts.pop()
    have = {int(m["i"]) for m in parsed}
    for i in range(n):
        run_id = f"{base}-shard{i}of{n}"
        if i not in have or not records.is_complete(results.run_dir(out_dir, run_id)):
            raise ThawError(f"shard {run_id} is missing or unfinished in {out_dir}; re-run that shard alone "
                            f"(eval.shard={i} eval.shards={n}), then merge again")
    folders = [results.run_dir(out_dir, f"{base}-shard{i}of{n}") for i in range(n)]
    spec = {k: v for k, v in json.loads((folders[0] / records.SPEC_FILE).read_text()).items()
            if k not in ("shard", "shards")}
    rows = {}
    for folder in folders:
        for row in results.read_episodes(folder):
            rows[(row["task"], row["episode"])] = row  # dedup by episode
    order = episode_list(spec["tasks"], spec["episodes_per_task"])
    missing = [k for k in order if k not in rows]
    if missing:
        raise ThawError(f"merged shards of {base} lack {len(missing)} episodes (first: {missing[0]})")
    first = results.read_eval(folders[0])
    devices = [results.read_eval(f).device for f in folders]
    device = dict(first.device)
    if any(d != first.device for d in devices):  # shards ran on different machines: keep them all
        device["shards"] = devices
    run = results.read_run(folders[0])
    merged = results.RunRecord(**{**asdict(run), "run_id": base})
    results.write_run(out_dir, merged)
    atomic_write_json(results.run_dir(out_dir, base) / records.SPEC_FILE, {**spec, "shards": 1, "shard": 0})
    record = results.EvalRecord(**{**asdict(first), "run_id": base, "device": device, "complete": True})
    results.write_eval(out_dir, record, episodes=[rows[k] for k in order])
    return base
