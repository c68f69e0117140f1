"""`thaw eval --compare A B`: two policies on matched episodes, in rounds, until the answer is known.

Round k evaluates episodes (k-1)·r .. k·r-1 of every task with both policies, through the same
runner as `thaw eval` (harness.eval.runner.evaluate, its `upto`): matched episodes share the
task, the episode index and the eval seed, so the same initial state and the same policy noise
seed (harness.eval.episodes). After each round the paired differences B − A of the round's
episodes feed an anytime-valid confidence sequence (harness.sequential); the comparison stops
when it excludes 0, when it is at most `width` points wide, or at the cap of `max_episodes`
matched episodes, whichever comes first. Reading it after every round costs no error rate.

Each arm is a run folder like any evaluation's, its spec and tags naming the comparison (so its
run id is never a fixed-size evaluation's); the comparison's own record,
`<store>/sequential-<A>-vs-<B>-s<seed>-<slot>-<digest>.json`, lists every round's sequence and
says why and at which round it stopped. A killed comparison resumes: the rounds already evaluated
are read back (the sequence is a function of the pairs in their order) and only the rest run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import results
from harness.config_schema import RunConfig
from harness.errors import ThawError
from harness.eval import external, records
from harness.io import atomic_write_json, read_json_file
from harness.locks import acquire_claim
from harness.sequential import METHOD, BettingCS, Sequence, stop_reason

ROUND_PAIRS = 20  # the default round: about this many matched episodes, at least one per task


@dataclass(frozen=True)
class Design:
    alpha: float = 0.05
    width: float | None = None  # points: stop once the sequence is at most this wide
    max_episodes: int | None = None  # matched episodes per arm (default: the config's fixed design)
    round_episodes: int | None = None  # episodes per task per round (default: about ROUND_PAIRS a round)
    errors_as_failures: bool = False  # default: a pair with an error episode leaves the sequence


WHY = {"excludes 0": "the confidence sequence excludes 0", "narrow": "the confidence sequence is narrow enough",
       "cap": "the cap on matched episodes was reached"}


def _check(cfg: RunConfig, design: Design) -> None:
    if external.is_external(cfg.data.benchmark):
        raise ThawError(f"thaw eval --compare runs the in-process benchmarks; {cfg.data.benchmark} is evaluated "
                        "through its own client: evaluate both checkpoints and compare with thaw variance --compare")
    if cfg.eval.shards != 1:
        raise ThawError("thaw eval --compare evaluates in rounds, not in shards: set eval.shards=1")
    if not 0 < design.alpha < 1:
        raise ThawError(f"--alpha must be in (0, 1), e.g. 0.05; got {design.alpha}")
    if design.width is not None and not design.width > 0:
        raise ThawError(f"--width is in points and must be > 0, e.g. 10; got {design.width}")


def plan(cfg: RunConfig, a: str, b: str, eval_seed: int, device_slot: str, design: Design) -> dict[str, Any]:
    """What the comparison runs: tasks, per-task cap and round, each arm's config, sequential spec
    and run id, and the record's path. Nothing is evaluated."""
    from harness.eval.runner import _check_benchmark, _policy_meta, evaluation_base_id

    _check(cfg, design)
    tasks = _check_benchmark(cfg)
    cap = design.max_episodes or cfg.eval.episodes_per_task * len(tasks)
    per_task = cap // len(tasks)
    if per_task < 1:
        raise ThawError(f"--max-episodes {cap} is fewer than one episode for each of the {len(tasks)} tasks; "
                        f"use at least {len(tasks)}")
    size = design.round_episodes or max(1, ROUND_PAIRS // len(tasks))
    size = min(size, per_task)
    ids = {arm: _policy_meta(ck)["id"] for arm, ck in (("A", a), ("B", b))}
    common = {"method": METHOD, "alpha": design.alpha, "width": design.width, "max_episodes": per_task * len(tasks),
              "round_episodes": size, "errors_as_failures": design.errors_as_failures, "a": ids["A"], "b": ids["B"]}
    arm_cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, episodes_per_task=per_task))
    arms = {}
    for arm, ck in (("A", a), ("B", b)):
        spec = {**common, "arm": arm}
        arms[arm] = {"checkpoint": ck, "checkpoint_id": ids[arm], "sequential": spec,
                     "run_id": evaluation_base_id(arm_cfg, ck, eval_seed, device_slot, sequential=spec)}
    digest = hashlib.sha256(json.dumps([arms["A"]["run_id"], arms["B"]["run_id"]]).encode()).hexdigest()[:8]
    name = f"sequential-{ids['A']}-vs-{ids['B']}-s{eval_seed}-{device_slot}-{digest}.json"
    return {"tasks": tasks, "per_task": per_task, "round": size, "common": common, "cfg": arm_cfg, "arms": arms,
            "name": name}


def compare(cfg: RunConfig, a: str, b: str, eval_seed: int, device_slot: str, out_dir: str | Path,
            design: Design = Design(), tags: dict[str, Any] | None = None, progress: bool = False,
            say=print) -> dict[str, Any]:
    """Evaluate A and B in rounds until the sequence answers; -> the comparison's record (also
    written to the store). Re-running a finished comparison reads its record and runs nothing."""
    from harness.eval.runner import evaluate

    out_dir = Path(out_dir)
    p = plan(cfg, a, b, eval_seed, device_slot, design)
    path = out_dir / p["name"]
    if path.is_file():
        record = read_json_file(path, "sequential comparison record")
        if record.get("stopped"):
            return record
    tasks, per_task, size = p["tasks"], p["per_task"], p["round"]
    cs, rounds, stop = BettingCS(design.alpha), [], None
    for k in range(1, -(-per_task // size) + 1):
        lo, upto = (k - 1) * size, min(k * size, per_task)
        keys = [(t, e) for t in tasks for e in range(lo, upto)]
        rows = {}
        for arm, info in p["arms"].items():
            folder = results.run_dir(out_dir, info["run_id"])
            if not _has(folder, keys):  # a resumed comparison: rounds already evaluated are read back
                evaluate(p["cfg"], info["checkpoint"], eval_seed, device_slot, out_dir, tags=tags, progress=progress,
                         sequential=info["sequential"], upto=upto)
            rows[arm] = {(r["task"], r["episode"]): r for r in results.read_episodes(folder)}
        diffs, errors = paired(rows["A"], rows["B"], keys, design.errors_as_failures)
        seq = cs.update(diffs)
        rounds.append({"round": k, "episodes_per_task": upto, "pairs": seq.n, "error_pairs": errors,
                       **_points(seq)})
        say(f"round {k}: {seq.n} matched pairs, B - A {seq.mean:+.1f} points, {100 * (1 - design.alpha):g}% "
            f"confidence sequence [{seq.low:+.1f}, {seq.high:+.1f}]" + (f" ({errors} pairs with an error left out)"
                                                                      if errors and not design.errors_as_failures else ""))
        reason = stop_reason(seq, design.width) or ("cap" if upto >= per_task else None)
        if reason:
            stop = {"reason": reason, "why": WHY[reason], "round": k, "episodes_per_task": upto,
                    "episodes": upto * len(tasks), "pairs": seq.n, "scenes": upto * len(tasks),
                    "error_pairs": sum(r["error_pairs"] for r in rounds), **_points(seq)}
            break
    for info in p["arms"].values():
        _close(out_dir, info["run_id"], tasks, stop)
    record = {"kind": "sequential-compare", **p["common"], "eval_seed": eval_seed, "device_slot": device_slot,
              "tasks": tasks, "arms": {arm: {"checkpoint_id": info["checkpoint_id"], "run_id": info["run_id"]}
                                       for arm, info in p["arms"].items()},
              "rounds": rounds, "stopped": stop}
    atomic_write_json(path, record)
    return record


def _keys(tasks: list[str], upto: int) -> list[tuple[str, int]]:
    return [(t, e) for t in tasks for e in range(upto)]


def _points(seq: Sequence) -> dict[str, float]:
    return {"mean": round(seq.mean, 4), "low": round(seq.low, 4), "high": round(seq.high, 4)}


def _has(folder: Path, keys: list[tuple[str, int]]) -> bool:
    if not (folder / results.EPISODES_FILE).is_file():
        return False
    have = {(r["task"], r["episode"]) for r in results.read_episodes(folder)}
    return all(k in have for k in keys)


def paired(rows_a: dict, rows_b: dict, keys: list[tuple[str, int]], errors_as_failures: bool = False):
    """-> (B − A success differences of the matched episodes `keys`, in that order; how many pairs
    had an error episode). A pair is matched when both episodes started from the same scene with
    the same policy noise seed; anything else is refused, since the sequence assumes it."""
    diffs, errors = [], 0
    for key in keys:
        ra, rb = rows_a[key], rows_b[key]
        if (ra["seed"], ra.get("policy_seed")) != (rb["seed"], rb.get("policy_seed")):
            raise ThawError(f"episode {key[1]} of {key[0]}: the arms started from different scenes or noise seeds; "
                            "a sequential comparison needs matched episodes")
        bad = {results.end_reason(ra), results.end_reason(rb)} & set(results.ERROR_REASONS)
        if bad:
            errors += 1
            if not errors_as_failures:
                continue
        diffs.append(int(rb["success"]) - int(ra["success"]))
    return diffs, errors


def _close(out_dir: Path, run_id: str, tasks: list[str], stop: dict[str, Any]) -> None:
    """Finish an arm at the round the comparison stopped: its record holds the episodes evaluated,
    its spec says how many per task (so the store reads it as complete), its tags why it stopped."""
    folder = results.run_dir(out_dir, run_id)
    upto = stop["episodes_per_task"]
    spec = results.read_spec(folder)
    if not records.is_complete(folder):
        acquire_claim(folder, "evaluation run")
        rec = results.read_eval(folder)
        records.finish(out_dir, dataclasses.replace(rec, episodes_per_task=upto), _keys(tasks, upto))
    if spec["episodes_per_task"] != upto:  # after the record: a kill between the two is closed again
        results.write_spec(out_dir, run_id, {**spec, "episodes_per_task": upto})
    run = results.read_run(folder)
    stopped = {k: stop[k] for k in ("reason", "round", "pairs", "episodes", "mean", "low", "high")}
    results.write_run(out_dir, dataclasses.replace(
        run, tags={**run.tags, "sequential": {**run.tags.get("sequential", {}), "stopped": stopped}}))


def summary(record: dict[str, Any], path: Path) -> str:
    s = record["stopped"]
    level = f"{100 * (1 - record['alpha']):g}%"
    return (f"{record['b']} vs {record['a']}: stopped at round {s['round']} ({s['why']}): {s['pairs']} matched pairs "
            f"on {s['scenes']} scenes, B - A {s['mean']:+.1f} points, {level} confidence sequence "
            f"[{s['low']:+.1f}, {s['high']:+.1f}] ({record['method']}) -> {path}")
