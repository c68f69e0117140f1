"""Episode shards: separate processes or jobs run deterministic slices; one record joins them.

The contract every evaluator keeps (in-process runs, the LIBERO and RoboCasa-GR1 clients):
shard k of K runs items[k::K] of the evaluation's canonical (task, episode) list, records
"shard": k and "shards": K in its eval_spec.json, and its finished episode file holds exactly
those items, in that order. Interleaving the shards therefore rebuilds the canonical order
without knowing how a benchmark orders its tasks.

The merged folder is the base run id (the id an unsharded run of the same spec has), so a
merged evaluation and an unsharded one are interchangeable to everything downstream. A base
that is itself a shard id ("X-shard1of2", the slice one job of an array runs, split over client
processes) merges into that slice. A missing or unfinished shard is named, so only that shard
is re-run.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from harness import results
from harness.errors import ThawError
from harness.eval import records

SHARD = results.SHARD_RUN


def shard_run_id(base: str, shard: int, shards: int) -> str:
    return base if shards == 1 else f"{base}-shard{shard}of{shards}"


def slice_of(run_id: str) -> tuple[int, int]:
    """(k, K): the slice of the canonical list a run id names; (0, 1) for an unsharded id."""
    m = SHARD.match(run_id)
    return (int(m["i"]), int(m["n"])) if m else (0, 1)


def sub_slice(parent: tuple[int, int], j: int, n: int) -> tuple[int, int]:
    """Piece j of n of the slice items[k::K]: items[k::K][j::n] is items[k + K*j :: K*n]."""
    k, big_k = parent
    return k + big_k * j, big_k * n


def merge_shards(out_dir: str | Path, shard_run_ids: list[str], into: str | Path | None = None) -> str:
    """Join the complete shards `BASE-shardIofN` (I = 0..N-1) in `out_dir` into `BASE` in `into`
    (default `out_dir`) -> BASE."""
    out_dir = Path(out_dir)
    into = Path(into) if into is not None else out_dir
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
    specs = [results.read_spec(f) for f in folders]
    parent = slice_of(base)
    spec = {k: v for k, v in specs[0].items() if k not in records.SHARD_KEYS}
    total = len(spec["tasks"]) * spec["episodes_per_task"]
    pieces = []
    for i, (folder, shard_spec) in enumerate(zip(folders, specs, strict=True)):
        if {k: v for k, v in shard_spec.items() if k not in records.SHARD_KEYS} != spec:
            raise ThawError(f"shard {folder.name} evaluated a different spec than {folders[0].name}; "
                            "shards of one evaluation share everything but their slice")
        k, big_k = sub_slice(parent, i, n)
        if (shard_spec.get("shard", 0), shard_spec.get("shards", 1)) != (k, big_k):
            raise ThawError(f"shard {folder.name} ran slice {shard_spec.get('shard')} of {shard_spec.get('shards')}, "
                            f"its name says slice {k} of {big_k}")
        rows = results.read_episodes(folder)
        if len(rows) != len(range(k, total, big_k)):
            raise ThawError(f"shard {folder.name} holds {len(rows)} episodes, its slice has {len(range(k, total, big_k))}")
        pieces.append(rows)
    merged = [pieces[p % n][p // n] for p in range(sum(map(len, pieces)))]
    keys = [(row["task"], row["episode"]) for row in merged]
    if len(set(keys)) != len(keys):
        dup = next(key for key in keys if keys.count(key) > 1)
        raise ThawError(f"episode {dup} is in more than one shard of {base}: the shards sliced different lists")
    first = results.read_eval(folders[0])
    devices = [results.read_eval(f).device for f in folders]
    device = dict(first.device)
    if any(d != first.device for d in devices):  # shards ran on different machines: keep them all
        device["shards"] = devices
    run = results.read_run(folders[0])
    results.write_run(into, results.RunRecord(**{**asdict(run), "run_id": base}))
    results.write_spec(into, base, {**spec, "shards": parent[1], "shard": parent[0]})
    record = results.EvalRecord(**{**asdict(first), "run_id": base, "device": device, "complete": True})
    results.write_eval(into, record, episodes=merged)
    return base
