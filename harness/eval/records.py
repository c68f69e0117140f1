"""The run folder of one evaluation, written through harness.results.

    <out_dir>/<run_id>/run.json        kind "eval", the evaluated checkpoint, tags
    <out_dir>/<run_id>/eval_spec.json  what fixes the outcomes (tasks, episodes, replan, ...)
    <out_dir>/<run_id>/eval.json       the EvalRecord; complete=false until the last episode
    <out_dir>/<run_id>/episodes.jsonl  appended one finished episode at a time
    <out_dir>/<run_id>/videos/         optional mp4s of the first episodes per task

Resume: the finished episodes are read back and skipped; a re-run with a different spec into
the same folder is refused rather than mixed. On completion the episode file is rewritten
atomically, deduplicated and in canonical (task, episode) order, so a finished record is the
same however often it was interrupted.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

from harness import results
from harness.errors import ThawError
from harness.locks import acquire_claim, release_claim

SPEC_FILE = "eval_spec.json"
SHARD_KEYS = ("shard", "shards")  # which slice a job runs: shards of one evaluation share its base id


def run_id(spec: dict[str, Any], device_slot: str, variant: str = "") -> str:
    """The folder name of one evaluation: deterministic, so running it again finds (and resumes or
    skips) it. `spec` is what fixes the outcomes (eval_spec.json); `variant` a readable tag
    ("camera", "libero")."""
    import hashlib

    key = {k: v for k, v in spec.items() if k not in SHARD_KEYS}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:8]
    tag = f"-{variant}" if variant else ""
    return f"eval-{spec['checkpoint_id']}{tag}-s{spec['eval_seed']}-{device_slot}-{digest}"


def is_complete(folder: Path) -> bool:
    if not (folder / results.EVAL_FILE).is_file():
        return False
    return bool(results.read_eval(folder).complete)


def repair_tail(path: Path) -> None:
    """Cut a torn last line (a kill mid-write) so the next append starts on a fresh line."""
    if not path.is_file():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)
            f.flush()
            os.fsync(f.fileno())


def open_run(out_dir: Path, run: results.RunRecord, record: results.EvalRecord, spec: dict[str, Any]) -> set:
    """Create or reopen the run folder as its only writer; -> the (task, episode) keys already finished.

    The claim lasts until `finish` (or the process's end): a second evaluation of the same run id
    is refused in one line instead of interleaving its records with this one's."""
    folder = results.run_dir(out_dir, run.run_id)
    acquire_claim(folder, "evaluation run")
    if (folder / SPEC_FILE).is_file():
        stored = results.read_spec(folder)
        if stored != spec:
            diff = sorted(k for k in set(stored) | set(spec) if stored.get(k) != spec.get(k))
            raise ThawError(f"{folder} holds an evaluation with a different spec (differs in: {', '.join(diff)}); "
                            "use another out_dir or remove that folder")
    else:
        results.write_spec(out_dir, run.run_id, spec)
    if not (folder / results.RUN_FILE).is_file():
        results.write_run(out_dir, run)
    results.write_eval(out_dir, record)  # complete=False, this run's device fingerprint
    episodes = folder / results.EPISODES_FILE
    repair_tail(episodes)
    if not episodes.is_file():
        return set()
    return {(r["task"], r["episode"]) for r in results.read_episodes(folder)}


def abandon(out_dir: Path, run_id: str) -> None:
    """An evaluation that failed: with no finished episode its folder goes (a failed start leaves
    nothing behind); with some it stays, marked complete=false, for a re-run to resume."""
    folder = results.run_dir(out_dir, run_id)
    episodes = folder / results.EPISODES_FILE
    if folder.is_dir() and not (episodes.is_file() and episodes.stat().st_size):
        shutil.rmtree(folder, ignore_errors=True)
    release_claim(folder)


def pause(out_dir: Path, run_id: str) -> None:
    """Leave the run open (complete=false) for a later call to go on with: a sequential
    comparison's arm between rounds."""
    release_claim(results.run_dir(out_dir, run_id))


def append(out_dir: Path, run_id: str, row: dict[str, Any]) -> None:
    results.append_episodes(out_dir, run_id, [row])


def finish(out_dir: Path, record: results.EvalRecord, order: list[tuple[str, int]]) -> list[dict]:
    """Check every expected episode is there, rewrite them in order, mark the record complete."""
    folder = results.run_dir(out_dir, record.run_id)
    rows = {(r["task"], r["episode"]): r for r in results.read_episodes(folder)} if (
        folder / results.EPISODES_FILE).is_file() else {}
    missing = [k for k in order if k not in rows]
    if missing:
        raise ThawError(f"{folder}: {len(missing)} episodes missing (first: {missing[0]}); re-run to resume")
    ordered = [rows[k] for k in order]
    results.write_eval(out_dir, results.EvalRecord(**{**asdict(record), "complete": True}), episodes=ordered)
    release_claim(folder)
    return ordered
