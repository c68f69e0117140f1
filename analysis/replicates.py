"""Honest replication: evaluations that could not differ count once.

The protocol's device slots exist to measure how much the renderer and hardware move a score.
Two slots on one machine (the local profile), or on machines whose fingerprints match in every
field that decides the pixels and the arithmetic (GPU, driver, CUDA, torch, CPU and the kernels
torch dispatches to on it, MuJoCo, GL renderer), replay bit-identical episodes: counting both
would double n and shrink every std, CI and power figure by about sqrt(2) without any new
evidence. Such runs of one checkpoint, eval seed and eval config are collapsed into one
replicate, whose device_slot names every slot it stands for ("local-a+local-b"), so episodes
still pair across arms evaluated the same way.
"""

from __future__ import annotations

import pandas as pd

# fingerprint fields that say where a run ran, not on what: they differ between identical machines
LOCATION_FIELDS = ("device.host", "device.node", "device.slurm_job", "device.shards")
# run columns that are labels or bookkeeping, never part of what was evaluated
LABEL_COLUMNS = ("run_id", "created", "device_slot", "complete", "kind")


def _identity_columns(evals: pd.DataFrame) -> list[str]:
    return [c for c in evals.columns
            if c not in LABEL_COLUMNS and not c.startswith(LOCATION_FIELDS) and not c.startswith("tag.")]


def _key(row: pd.Series, cols: list[str]) -> tuple:
    # repr: cells may hold tuples (lists in the record) and NaN (a field another run lacks)
    return tuple(repr(v) for v in row[cols])


def collapse_replicates(runs: pd.DataFrame, episodes: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame, str | None]:
    """(runs, episodes, note): eval runs identical in checkpoint, seed, config and hardware become
    one; `note` says what was collapsed in one line (None when nothing was)."""
    evals = runs[runs["kind"] == "eval"]
    if evals.empty or not any(c.startswith("device.") for c in evals.columns):
        return runs, episodes, None
    cols = _identity_columns(evals)
    groups: dict[tuple, list[int]] = {}
    for i, row in evals.sort_values("run_id").iterrows():
        groups.setdefault(_key(row, cols), []).append(i)
    merged = {k: idx for k, idx in groups.items() if len(idx) > 1}
    if not merged:
        return runs, episodes, None
    runs = runs.copy()
    drop, slots_seen = [], set()
    for idx in merged.values():
        slots = sorted({str(runs.at[i, "device_slot"]) for i in idx})
        slots_seen.update(slots)
        runs.at[idx[0], "device_slot"] = "+".join(slots)
        drop += idx[1:]
    dropped_ids = set(runs.loc[drop, "run_id"])
    runs = runs.drop(index=drop)
    episodes = episodes[~episodes["run_id"].isin(dropped_ids)]
    note = (f"{len(drop) + len(merged)} eval runs on identical hardware (device slots {', '.join(sorted(slots_seen))} "
            f"share one fingerprint) count as {len(merged)} replicates: their episodes are the same, so the "
            "device factor is not measured here (it needs slots that run on two kinds of hardware, GPUs of two "
            "models or drivers that the profile's slots select, e.g. --constraint=a100 and --constraint=rtx5090 "
            "on a cluster that has both; slots on one machine, as on a single-host test cluster, are one kind)")
    return runs, episodes, note
