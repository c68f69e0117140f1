"""vla-eval's result files into the results store, so analysis (tables, variance, paired
comparisons) reads them like the harness's own evaluations.

A vla-eval result (one per benchmark, or one per shard of it) nests episode -> task -> benchmark:

    {"benchmark", "mode", "harness_version", "created_at", "config": {"params": {"seed", "suite", ...}},
     "seed"?, "metric_keys"?, "mean_success"?, "server_info"?, "shard"?: {"id", "total"}, "partial"?,
     "tasks": [{"task", "num_episodes", "num_errors"?, "avg_steps", "mean_success"?,
                "episodes": [{"episode_id", "metrics": {"success", ...}, "steps"?, "elapsed_sec"?,
                              "failure_reason"?, "failure_detail"?}]}]}

An episode with a failure_reason (the client or server failed, not the policy) counts as a failure
in vla-eval's own rates, and does here: its row has success false and keeps `failure_reason` and
`failure_detail`, and the record's tags count them (`vla_eval.errors`). Shards of one evaluation are
imported together into one record; a partial result (a run that stopped early) is marked incomplete.
When the policy was served by `thaw serve --protocol vla-eval`, the served metadata in `server_info`
gives the checkpoint, the device fingerprint and the replan interval.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from harness import results as store
from harness.errors import ThawError
from harness.io import read_text


class VlaEvalResultError(ThawError):
    """A file is not a vla-eval result, or shards do not belong together; the message names it."""


def read_result(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise VlaEvalResultError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("tasks"), list) or "benchmark" not in data:
        raise VlaEvalResultError(f"{path}: not a vla-eval result (expected 'benchmark' and a 'tasks' list)")
    for task in data["tasks"]:
        if not isinstance(task, dict) or not isinstance(task.get("episodes"), list) or "task" not in task:
            raise VlaEvalResultError(f"{path}: every task needs 'task' and an 'episodes' list")
    return data


def _seed(data: dict[str, Any]) -> int:
    seed = data.get("seed", (data.get("config") or {}).get("params", {}).get("seed"))
    return int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else 0


def episode_rows(data: dict[str, Any], where: str) -> list[dict[str, Any]]:
    params = (data.get("config") or {}).get("params") or {}
    suite = str(params.get("suite") or data["benchmark"])
    seed = _seed(data)
    rows = []
    for task in data["tasks"]:
        for i, ep in enumerate(task["episodes"]):
            metrics = ep.get("metrics") if isinstance(ep.get("metrics"), dict) else {}
            wall = ep.get("elapsed_sec")
            row = {"task": str(task["task"]), "suite": suite, "episode": int(ep.get("episode_id", i)), "seed": seed,
                   "success": bool(metrics.get("success", False)), "steps": int(ep.get("steps") or 0),
                   "return": None, "wall_s": float(wall) if isinstance(wall, int | float) else None}
            if ep.get("failure_reason"):
                row["failure_reason"] = str(ep["failure_reason"])
                row["failure_detail"] = None if ep.get("failure_detail") is None else str(ep["failure_detail"])
            rows.append(store.check_episode(row, where))
    return rows


def import_results(paths: list[str | Path], root: str | Path, run_id: str | None = None,
                   checkpoint_id: str | None = None, device_slot: str | None = None) -> store.EvalRecord:
    """Write the vla-eval result `paths` (one evaluation, maybe sharded) as one eval record under `root`."""
    if not paths:
        raise VlaEvalResultError("no vla-eval result files given")
    datas = [read_result(p) for p in paths]
    first = datas[0]
    for p, d in zip(paths, datas, strict=True):
        if d["benchmark"] != first["benchmark"] or _seed(d) != _seed(first):
            raise VlaEvalResultError(f"{p}: benchmark {d['benchmark']!r} seed {_seed(d)} differs from {paths[0]}'s "
                                     f"({first['benchmark']!r}, seed {_seed(first)}): import them separately")
    shards = sorted(int((d.get("shard") or {}).get("id", 0)) for d in datas)
    total = (first.get("shard") or {}).get("total")
    if total is not None and shards != list(range(int(total))):
        missing = sorted(set(range(int(total))) - set(shards))
        raise VlaEvalResultError(f"shards of {first['benchmark']}: expected {total}, got ids {shards}"
                                 + (f" (missing {missing})" if missing else ""))
    rows = [r for p, d in zip(paths, datas, strict=True) for r in episode_rows(d, str(p))]
    served = (first.get("server_info") or {}).get("thaw") or {}
    checkpoint_id = checkpoint_id or served.get("checkpoint")
    if not checkpoint_id:
        raise VlaEvalResultError("the result does not say which checkpoint was served (no thaw server_info): "
                                 "pass --checkpoint-id")
    checkpoint_id = Path(str(checkpoint_id)).name if "/" in str(checkpoint_id) else str(checkpoint_id)
    device = served.get("device") if isinstance(served.get("device"), dict) else {}
    slot = device_slot or device.get("gpu") or device.get("cpu") or "unknown"
    benchmark = f"vla-eval:{first['benchmark']}"
    seed = _seed(first)
    run_id = run_id or store_safe(f"vla-eval-{first['benchmark']}-{checkpoint_id}-seed{seed}-{slot}")
    tasks = {r["task"] for r in rows}
    errors = sum(1 for r in rows if "failure_reason" in r)
    store.write_run(root, store.RunRecord(
        run_id=run_id, kind="eval", config={"vla_eval": first.get("config") or {}},
        tags={"source": "vla-eval", "vla_eval.harness_version": first.get("harness_version"),
              "vla_eval.errors": errors, "vla_eval.mode": first.get("mode")},
        checkpoint={"id": checkpoint_id, "path": served.get("checkpoint")}))
    record = store.EvalRecord(
        run_id=run_id, checkpoint_id=checkpoint_id, benchmark=benchmark, eval_seed=seed, device_slot=str(slot),
        device=device, episodes_per_task=max((sum(r["task"] == t for r in rows) for t in tasks), default=0),
        replan_every=served.get("replan_steps"), complete=not any(d.get("partial") for d in datas))
    store.write_eval(root, record, rows)
    return record


def store_safe(text: str) -> str:
    """`text` as a run id: characters outside the store's alphabet become '-'."""
    out = "".join(c if c.isalnum() or c in "._-" else "-" for c in text).strip("-.")
    return out[:128] or "vla-eval"
