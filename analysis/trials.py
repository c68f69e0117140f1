"""Real-robot trials (Table III): one outcome per (policy, task, platform, trial), Wilson CIs.

Trials live in `<results>/trials.jsonl` (harness.results). There is no simulator to re-run, so
a trial is a person's record: `thaw trials add` appends outcomes, `thaw trials import` reads a
CSV with the columns policy, task, platform, success (1/0, true/false, yes/no) and optionally
trial and note.

A person's record cannot be re-run, so the file seals itself: its last line holds the sha256 of the
lines above it (written in the same atomic write), and a file whose rows differ from it (a flipped
bit, a hand edit) is refused in one line rather than counted. A file written before the seal is
read as it is, and sealed by the next recording.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from pathlib import Path
from statistics import NormalDist
from typing import Any

from harness import results as store
from harness.errors import ThawError
from harness.io import atomic_write_text
from harness.locks import serialized

TRIAL_COLUMNS = ["policy", "task", "platform", "trial", "success", "note"]
_TRUE, _FALSE = {"1", "true", "yes", "y", "success", "s"}, {"0", "false", "no", "n", "fail", "failure", "f"}


def parse_success(value: Any, where: str) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ThawError(f"{where}: success must be 1/0, true/false or yes/no, got {value!r}")


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (stays inside [0, 1], sane at k=0 or n)."""
    if n <= 0:
        raise ValueError("wilson interval needs n >= 1")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


SEAL = "trials_sha256"  # the key of the last line: sha256 of the file's text above it


def _lines(rows: list[dict[str, Any]]) -> str:
    return "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in rows)


def _write_sealed(path: Path, rows: list[dict[str, Any]]) -> None:
    body = _lines(rows)
    atomic_write_text(path, body + json.dumps({SEAL: hashlib.sha256(body.encode()).hexdigest(),
                                               "rows": len(rows)}) + "\n")


def _unsealed(path: Path, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows above the seal, checked against it; a file without one as it is."""
    seals = [i for i, r in enumerate(rows) if SEAL in r]
    if not seals:
        return rows
    above = path.read_bytes().decode("utf-8", errors="replace").rstrip("\n").rpartition("\n")[0]
    body = above + "\n" if above else ""
    if seals != [len(rows) - 1] or hashlib.sha256(body.encode()).hexdigest() != rows[-1][SEAL]:
        raise ThawError(f"{path}: its trials differ from the digest its last line records (damaged, or edited "
                        "by hand); restore it from a copy, or, to keep a deliberate edit, delete that last line "
                        "(the next `thaw trials add` or `import` seals the file again)")
    return rows[:-1]


def read_trials(root: str | Path) -> list[dict[str, Any]]:
    path = store.trials_path(root)
    rows = _unsealed(path, store.read_jsonl(path)) if path.is_file() else []
    for i, row in enumerate(rows, 1):
        trial = row.get("trial")
        if isinstance(trial, bool) or not isinstance(trial, int) or trial < 0:
            raise ThawError(f"{path}:{i}: trial must be a whole number >= 0, got {trial!r}; fix or remove that line")
    return rows


def _check(row: dict[str, Any], where: str) -> dict[str, Any]:
    for key in ("policy", "task", "platform"):
        if not str(row.get(key) or "").strip():
            raise ThawError(f"{where}: '{key}' is empty")
    return {"policy": str(row["policy"]).strip(), "task": str(row["task"]).strip(),
            "platform": str(row["platform"]).strip(), "success": parse_success(row.get("success"), where),
            "trial": _trial_number(row.get("trial"), where),
            "note": str(row.get("note") or "")}


def _trial_number(value: Any, where: str) -> int | None:
    """A trial index: a whole number >= 0, or empty (numbered after the cell's recorded trials)."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    text = str(value).strip()
    if isinstance(value, bool) or not (isinstance(value, int) or (text.isdigit() and len(text) <= 9)):
        raise ThawError(f"{where}: trial must be a whole number >= 0 (or empty to number it), got {value!r}")
    return int(text)


def add_trials(root: str | Path, policy: str, task: str, platform: str, outcomes: list[Any],
               note: str = "") -> list[dict[str, Any]]:
    """Append outcomes, numbering trials after those already recorded for the same cell."""
    rows = [_check({"policy": policy, "task": task, "platform": platform, "success": o, "note": note},
                   f"outcome {i + 1}") for i, o in enumerate(outcomes)]
    with serialized(store.trials_path(root)):
        _append_numbered(root, rows)
    return rows


def import_csv(root: str | Path, csv_path: str | Path) -> int:
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise ThawError(f"trials CSV '{csv_path}' not found")
    try:
        with open(csv_path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in ("policy", "task", "platform", "success") if c not in (reader.fieldnames or [])]
            if missing:
                raise ThawError(f"{csv_path}: missing column '{missing[0]}' (need policy, task, platform, success)")
            rows = [_check(r, f"{csv_path}:{i}") for i, r in enumerate(reader, 2)]
    except UnicodeDecodeError as exc:
        raise ThawError(f"{csv_path}: not UTF-8 text (byte {exc.start}); save the CSV as UTF-8") from None
    # all rows are checked before anything is written, so a bad line leaves the store untouched
    with serialized(store.trials_path(root)):
        _append_numbered(root, rows)
    return len(rows)


def _append_numbered(root: str | Path, rows: list[dict[str, Any]]) -> None:
    """Number rows without a trial index after those recorded for their cell; rewrite the store.
    Callers hold the store's lock, so concurrent recorders each keep every row they add."""
    existing = read_trials(root)
    counts: dict[tuple, int] = {}
    for r in existing:
        key = (r["policy"], r["task"], r["platform"])
        counts[key] = counts.get(key, 0) + 1
    taken = {(r["policy"], r["task"], r["platform"], r.get("trial")) for r in existing}
    for r in rows:
        key = (r["policy"], r["task"], r["platform"])
        if r["trial"] is None:
            r["trial"] = counts.get(key, 0)
            while (*key, r["trial"]) in taken:
                r["trial"] += 1
        if (*key, r["trial"]) in taken:  # one trial is one outcome: a second row for it is a mistake
            raise ThawError(f"trial {r['trial']} of policy {key[0]!r}, task {key[1]!r}, platform {key[2]!r} is "
                            f"already recorded in {store.trials_path(root)}; leave 'trial' empty to number it")
        taken.add((*key, r["trial"]))
        counts[key] = counts.get(key, 0) + 1
    _write_sealed(store.trials_path(root), existing + rows)


def summarize_trials(trials) -> Any:
    """Per (policy, task, platform): k, n, rate %, Wilson 95% CI in %."""
    import pandas as pd

    if trials.empty:
        return pd.DataFrame(columns=["policy", "task", "platform", "k", "n", "rate", "ci_low", "ci_high"])
    g = trials.groupby(["policy", "task", "platform"], sort=False)["success"]
    out = g.agg(k="sum", n="count").reset_index()
    out["k"] = out["k"].astype(int)
    out["rate"] = 100.0 * out["k"] / out["n"]
    ci = [wilson(k, n) for k, n in zip(out["k"], out["n"], strict=True)]
    out["ci_low"] = [100 * lo for lo, _ in ci]
    out["ci_high"] = [100 * hi for _, hi in ci]
    return out
