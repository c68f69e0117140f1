"""The results store: the on-disk source of truth every table and figure is computed from.

Layout (schema version 1)::

    <root>/
      <run_id>/
        run.json          every run (train or eval): what it is and how it was configured
        eval.json         eval runs only: the evaluation record (checkpoint, seed, device)
        episodes.jsonl    eval runs only: one JSON object per line, one line per episode
        memberships/      eval runs shared by several sweeps: one JSON object of tags per sweep cell
                          that counts the run besides the one that wrote it (add_membership)
        digests.json      the digest of every file above as it was written (harness.integrity):
                          a record edited afterwards (a seed, a config key, a spec's episode count)
                          is refused in one line when it is read
      trials.jsonl        real-robot trials (Table III), one JSON object per line

run.json::

    {"schema": 1, "run_id": "eval-3f2a...", "kind": "train" | "eval", "created": "2026-...Z",
     "config": {...nested RunConfig dict...},
     "tags": {"sweep": "paper-main", "cell": "c-1a2b", "study": "main", "trial": 3, ...},
     "checkpoint": {"id": "ckpt-...", "path": "runs/x/step-30000", "step": 30000,
                    "source": "trained" | "released"}}

  For an eval run, `config` is the resolved config of the checkpoint it evaluates (so a table
  can select "align.weight>0" on eval runs directly), and `checkpoint` names that checkpoint.
  `tags` are free-form labels a sweep attaches. Tables select runs by config keys and by the
  `study` tag: "main" (the 2-seed x 2-device protocol runs of Tables I/II), "students" (IV),
  "layer" (V), "teacher" (VI), "lambda". `checkpoint.source` is "released" for a published
  checkpoint re-evaluated by us (the dagger row of Table II); absent means "trained".

eval.json::

    {"schema": 1, "run_id": ..., "checkpoint_id": ..., "benchmark": "libero" | "robocasa-gr1" | ...,
     "eval_seed": 0, "device_slot": "a100", "device": {"gpu": ..., "driver": ..., "cuda": ...,
     "torch": ..., "cpu": ..., "cpu_capability": ..., "cpu_limits": ..., "mujoco_gl": ..., "renderer": ...},
     "episodes_per_task": 50, "complete": true}

`device` is harness.eval.fingerprint's, read where the evaluation ran. A benchmark whose client
runs in its own environment (LIBERO, RoboCasa-GR1) records the serving process's fingerprint (what
computed the actions) with the client's own `client`, `host`, `node`, `mujoco` and `mujoco_gl`.

episodes.jsonl, one line per episode::

    {"task": "pick_up_the_black_bowl", "suite": "libero_spatial", "episode": 0, "seed": 1234,
     "success": true, "steps": 143, "return": null, "wall_s": 4.2, "end_reason": "success"}

  `end_reason` (optional, END_REASONS below) says why the episode ended; an error reason may
  come with a one-line `end_detail`.

Why JSON lines: an evaluation appends one finished episode at a time, so a killed evaluation
keeps every finished episode and resumes after them. A line is written whole and flushed; a
torn last line (the process died mid-write) is dropped by the reader, never half-parsed.
Every other file is written atomically (temp file in the same folder, fsync, rename).
This module needs only the standard library; `analysis` turns it into DataFrames.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.io import atomic_write_text, read_json_file, read_text

SCHEMA = 1
RUN_FILE, EVAL_FILE, EPISODES_FILE, TRIALS_FILE = "run.json", "eval.json", "episodes.jsonl", "trials.jsonl"
SPEC_FILE = "eval_spec.json"  # what fixes an evaluation's outcomes (harness.eval.records writes it)
KINDS = ("train", "eval")
RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
# one slice of a sharded evaluation (harness.eval.shards writes them, then merges them into BASE):
# a part of a run, never a run of its own
SHARD_RUN = re.compile(r"^(?P<base>.+)-shard(?P<i>\d+)of(?P<n>\d+)$")
# Episode fields: name -> accepted Python types (None allowed where listed).
EPISODE_FIELDS: dict[str, tuple[type, ...]] = {
    "task": (str,),
    "suite": (str,),
    "episode": (int,),
    "seed": (int,),
    "success": (bool,),
    "steps": (int,),
    "return": (int, float, type(None)),
    "wall_s": (int, float, type(None)),
}


# Why an episode ended (episodes.jsonl "end_reason", optional: a record without one is read as
# "success" or "step_limit" from its success field). Outcomes count in success rates; errors are
# episodes that never reached an outcome (the simulator, the policy or its server, the client
# failed) and are counted apart, or as failures where asked (analysis.load).
OUTCOME_REASONS = ("success", "failure", "step_limit")
ERROR_REASONS = ("env_error", "policy_error", "server_error", "nonfinite_action", "client_error")
END_REASONS = OUTCOME_REASONS + ERROR_REASONS


def end_reason(row: dict[str, Any]) -> str:
    """The episode's end reason, from its record or, for a record without one, from `success`."""
    return row.get("end_reason") or ("success" if row.get("success") else "step_limit")


class ResultsError(ThawError):
    """A results file is missing, malformed or inconsistent; the message names the file."""


# --- atomic file writes ------------------------------------------------------------------------

def _text(path: Path) -> str:
    try:
        return read_text(path, "results file")
    except ThawError as exc:
        raise ResultsError(str(exc)) from None


def read_json(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: file not found")
    try:
        data = read_json_file(path, "results file")
    except ThawError as exc:
        raise ResultsError(str(exc)) from None
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def write_jsonl_atomic(path: str | Path, rows: Iterable[dict[str, Any]]) -> Path:
    return atomic_write_text(path, "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in rows))


def append_jsonl(path: str | Path, rows: Iterable[dict[str, Any]]) -> None:
    """Append whole lines and flush them to disk (the resumable path of a running evaluation)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in rows)
    with open(path, "a", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a JSON-lines file; a torn final line (no newline, not JSON) is dropped."""
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: file not found")
    text = _text(path)
    lines = text.split("\n")
    rows = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines):  # last piece had no newline: a write that was cut off
                break
            raise ResultsError(f"{path}:{i}: not valid JSON") from None
        if not isinstance(row, dict):
            raise ResultsError(f"{path}:{i}: expected a JSON object per line")
        rows.append(row)
    return rows


# --- records -----------------------------------------------------------------------------------

def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass(frozen=True)
class RunRecord:
    run_id: str
    kind: str
    config: dict[str, Any] = field(default_factory=dict)
    tags: dict[str, Any] = field(default_factory=dict)
    checkpoint: dict[str, Any] = field(default_factory=dict)
    created: str = field(default_factory=_now)
    schema: int = SCHEMA

    def validate(self, where: str = "run.json") -> RunRecord:
        if not isinstance(self.run_id, str) or not RUN_ID.match(self.run_id):
            raise ResultsError(f"{where}: run_id {self.run_id!r} must be letters, digits, '.', '_' or '-'")
        if self.kind not in KINDS:
            raise ResultsError(f"{where}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        for name in ("config", "tags", "checkpoint"):
            if not isinstance(getattr(self, name), dict):
                raise ResultsError(f"{where}: {name} must be a JSON object")
        if self.schema != SCHEMA:
            raise ResultsError(f"{where}: schema {self.schema} is not the supported schema {SCHEMA}")
        return self


@dataclass(frozen=True)
class EvalRecord:
    run_id: str
    checkpoint_id: str
    benchmark: str
    eval_seed: int
    device_slot: str
    device: dict[str, Any] = field(default_factory=dict)
    episodes_per_task: int | None = None
    replan_every: int | None = None  # actions executed per policy call, as the rollouts used it
    complete: bool = True
    schema: int = SCHEMA

    def validate(self, where: str = "eval.json") -> EvalRecord:
        for name in ("run_id", "checkpoint_id", "benchmark", "device_slot"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ResultsError(f"{where}: {name} must be a non-empty string, got {getattr(self, name)!r}")
        if isinstance(self.eval_seed, bool) or not isinstance(self.eval_seed, int):
            raise ResultsError(f"{where}: eval_seed must be an integer, got {self.eval_seed!r}")
        if not isinstance(self.device, dict):
            raise ResultsError(f"{where}: device must be a JSON object (the device fingerprint)")
        return self


def _from_dict(cls, data: dict[str, Any], where: str):
    names = {f for f in cls.__dataclass_fields__}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ResultsError(f"{where}: unknown field '{unknown[0]}' (fields: {', '.join(sorted(names))})")
    try:
        return cls(**data).validate(where)
    except TypeError as exc:  # a required field is missing
        missing = str(exc).split("argument")[-1].strip(": ")
        raise ResultsError(f"{where}: missing field {missing}") from None


def check_episode(row: dict[str, Any], where: str) -> dict[str, Any]:
    for name, types in EPISODE_FIELDS.items():
        if name not in row:
            raise ResultsError(f"{where}: episode is missing '{name}'")
        value = row[name]
        # bool is an int subclass; only `success` may be a bool
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise ResultsError(f"{where}: episode field '{name}' has {value!r}, expected {types[0].__name__}")
        if isinstance(value, float) and not math.isfinite(value):  # NaN would reach every mean and table
            raise ResultsError(f"{where}: episode field '{name}' is {value!r}, expected a finite number")
    reason = row.get("end_reason")
    if reason is not None and reason not in END_REASONS:
        raise ResultsError(f"{where}: episode end_reason {reason!r} is not one of {', '.join(END_REASONS)}")
    if reason is not None and (reason == "success") != row["success"]:
        raise ResultsError(f"{where}: episode end_reason {reason!r} contradicts success={row['success']}")
    return row


# --- the store ---------------------------------------------------------------------------------

def run_dir(root: str | Path, run_id: str) -> Path:
    if not RUN_ID.match(run_id):
        raise ResultsError(f"run_id {run_id!r} must be letters, digits, '.', '_' or '-'")
    return Path(root) / run_id


def _write_record(folder: Path, name: str, data: dict[str, Any]) -> Path:
    """A run's record file, written atomically with its digest in the folder's manifest: an edit made
    after it was written (a config key, a seed, a spec's episode count) is refused when it is read."""
    from harness import integrity

    return integrity.write_json_recorded(folder, folder / name, data)


def _read_record(path: Path, what: str) -> dict[str, Any]:
    return _read_record_in(path.parent, path, what)


def _read_record_in(folder: Path, path: Path, what: str) -> dict[str, Any]:
    """A record file of `folder`, checked against the digest written with it (unlisted: as it is)."""
    from harness import integrity

    if path.is_file():
        try:
            integrity.verify(path, folder, what)
        except ThawError as exc:
            raise ResultsError(str(exc)) from None
    return read_json(path)


def write_run(root: str | Path, record: RunRecord) -> Path:
    record.validate()
    folder = run_dir(root, record.run_id)
    return _write_record(folder, RUN_FILE, asdict(record))


def write_spec(root: str | Path, run_id: str, spec: dict[str, Any]) -> Path:
    """An evaluation's spec (SPEC_FILE): what fixes its outcomes, and so how many episodes it holds."""
    return _write_record(run_dir(root, run_id), SPEC_FILE, spec)


def read_spec(folder: str | Path) -> dict[str, Any]:
    return _read_record(Path(folder) / SPEC_FILE, "evaluation spec")


def write_eval(root: str | Path, record: EvalRecord, episodes: Iterable[dict[str, Any]] | None = None) -> Path:
    """Write an evaluation record; with `episodes`, also replace the whole episode file atomically.

    Episodes are written first, so a record marked complete never points at missing episodes.
    """
    from harness import integrity

    record.validate()
    folder = run_dir(root, record.run_id)
    if episodes is not None:
        rows = [check_episode(dict(r), f"{folder / EPISODES_FILE}") for r in episodes]
        write_jsonl_atomic(folder / EPISODES_FILE, rows)
        # the finished episode file and how many episodes it holds: a line lost later is refused
        integrity.record(folder, [folder / EPISODES_FILE], episodes=len(rows))
    return _write_record(folder, EVAL_FILE, asdict(record))


def append_episodes(root: str | Path, run_id: str, episodes: Iterable[dict[str, Any]]) -> None:
    path = run_dir(root, run_id) / EPISODES_FILE
    append_jsonl(path, [check_episode(dict(r), str(path)) for r in episodes])


def read_run(folder: str | Path) -> RunRecord:
    path = Path(folder) / RUN_FILE
    return _from_dict(RunRecord, _read_record(path, "run record"), str(path))


def read_eval(folder: str | Path) -> EvalRecord:
    """The evaluation record. One marked complete is checked against what was written when it was
    completed (the episode file's digest) and against its spec (eval_spec.json: tasks x episodes,
    its slice of them): a record whose episode file holds another count is read as incomplete."""
    path = Path(folder) / EVAL_FILE
    record = _from_dict(EvalRecord, _read_record(path, "evaluation record"), str(path))
    if not record.complete:
        return record
    from dataclasses import replace

    from harness import integrity

    episodes = Path(folder) / EPISODES_FILE
    try:
        integrity.verify(episodes, folder, "episode file")
    except ThawError as exc:
        raise ResultsError(str(exc)) from None
    expected = expected_episodes(folder)
    if expected is not None and (not episodes.is_file() or len(read_episodes(folder, check=False)) != expected):
        return replace(record, complete=False)
    return record


def expected_episodes(folder: str | Path) -> int | None:
    """Episodes an evaluation's spec asks for (its shard's slice of tasks x episodes_per_task), or None
    where the folder has no eval_spec.json (a record written by hand or by an older tool)."""
    path = Path(folder) / SPEC_FILE
    if not path.is_file():
        return None
    spec = read_spec(folder)
    tasks, per_task = spec.get("tasks"), spec.get("episodes_per_task")
    shard, shards = spec.get("shard", 0) or 0, spec.get("shards", 1) or 1
    if not isinstance(tasks, list) or not all(isinstance(v, int) and not isinstance(v, bool)
                                              for v in (per_task, shard, shards)) or shards < 1:
        raise ResultsError(f"{path}: expected tasks (a list), episodes_per_task, shard and shards (integers)")
    return len(range(shard, len(tasks) * per_task, shards))


def read_episodes(folder: str | Path, check: bool = True) -> list[dict[str, Any]]:
    """Episodes of one eval run; duplicates of an episode index (a re-run shard) keep the last."""
    path = Path(folder) / EPISODES_FILE
    rows = read_jsonl(path)
    if check:
        for i, row in enumerate(rows, 1):
            check_episode(row, f"{path}:{i}")
    latest = {(r["suite"], r["task"], r["episode"]): r for r in rows}
    return list(latest.values()) if len(latest) != len(rows) else rows


MEMBERSHIPS_DIR = "memberships"


def add_membership(folder: str | Path, tags: dict[str, Any]) -> None:
    """File the run under `tags` too (another sweep's cell that shares this evaluation): one small file
    per tag set, named by its hash, so adding the same membership twice, or from two processes, is one."""
    import hashlib

    run = read_run(folder)
    if all(run.tags.get(k) == v for k, v in tags.items()):
        return
    body = json.dumps(tags, sort_keys=True)
    path = Path(folder) / MEMBERSHIPS_DIR / f"{hashlib.sha256(body.encode()).hexdigest()[:12]}.json"
    if not path.is_file():
        _write_record(Path(folder), f"{MEMBERSHIPS_DIR}/{path.name}", tags)


def memberships(folder: str | Path) -> list[dict[str, Any]]:
    """The tag sets a run is filed under besides its own (add_membership), in a stable order."""
    d = Path(folder) / MEMBERSHIPS_DIR
    if not d.is_dir():
        return []
    out = []
    for p in sorted(d.glob("*.json")):
        data = _read_record_in(Path(folder), p, "run membership")
        if not isinstance(data, dict):
            raise ResultsError(f"{p}: a membership must be a JSON object of tags")
        out.append(data)
    return out


def merged_tags(run: RunRecord, folder: str | Path) -> dict[str, Any]:
    """The run's tags with its memberships': a tag every set agrees on stays one value, one they differ
    on becomes a tuple of the values (first the run's own), so a filter `tag.study=students` finds a
    run that Table II's study wrote and Table IV's shares."""
    sets = [run.tags, *memberships(folder)]
    if len(sets) == 1:
        return dict(run.tags)
    out: dict[str, Any] = {}
    for key in dict.fromkeys(k for s in sets for k in s):
        values = list(dict.fromkeys(json.dumps(s[key], sort_keys=True) for s in sets if key in s))
        out[key] = json.loads(values[0]) if len(values) == 1 else tuple(json.loads(v) for v in values)
    return out


def tag_values(folder: str | Path, key: str) -> set[str]:
    """Every value of tag `key` the run is filed under (its own and its memberships'), as text."""
    return {str(s[key]) for s in [read_run(folder).tags, *memberships(folder)] if key in s}


def iter_run_dirs(root: str | Path) -> Iterator[Path]:
    """Folders under `root` holding a run.json, sorted by name; a missing root is an error."""
    root = Path(root)
    if not root.is_dir():
        raise ResultsError(f"results root '{root}' is not a folder")
    for child in sorted(root.iterdir()):
        if child.is_dir() and (child / RUN_FILE).is_file():
            yield child


def trials_path(root: str | Path) -> Path:
    return Path(root) / TRIALS_FILE


DDOF = 1  # every std the harness reports is the sample std over runs


def mean_std(values) -> tuple[float | None, float | None, int]:
    """(mean, sample std with ddof=1, n) of the finite values; std is None below 2 values, mean None at 0.
    The one definition the per-cell aggregates, the analysis and the tables share."""
    import math

    import numpy as np

    v = np.asarray([float(x) for x in values if x is not None and math.isfinite(float(x))], dtype=float)
    if v.size == 0:
        return None, None, 0
    std = float(np.std(v, ddof=DDOF)) if v.size > 1 else None
    return float(v.mean()), std if std is None or math.isfinite(std) else None, int(v.size)

