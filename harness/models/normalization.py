"""The state/action statistics a policy was trained with, kept beside it as normalization.json.

The policy predicts normalised actions and expects a normalised state, so evaluation must use
the very statistics of its training dataset. They live inside the policy folder, next to
policy.json (as openpi keeps them in a checkpoint's assets): training writes them into every
checkpoint's policy folder, export copies them, `thaw init` writes identity statistics.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from harness import integrity
from harness.data.stats import Normalizer
from harness.errors import ThawError
from harness.io import atomic_write_json, read_json_file

FILE = "normalization.json"


def find_normalization(folder: str | Path) -> Path | None:
    path = Path(folder) / FILE
    return path if path.is_file() else None


def write_normalization(folder: str | Path, state: dict, action: dict) -> Path:
    """`state`/`action`: {"mode": one of harness.data.stats.MODES, "stats": {mean, std, min, ...}},
    optionally "clip": true and a "mask" among the stats (harness.data.stats.Normalizer)."""
    path = atomic_write_json(Path(folder) / FILE, {"state": state, "action": action})
    integrity.record(folder, [path])
    return path


def write_identity_normalization(folder: str | Path, state_dim: int, action_dim: int) -> Path:
    """Pass-through statistics for a policy no dataset has trained (`thaw init`): it can be served and
    evaluated in smoke tests; the file says so, so nobody takes it for a dataset's statistics."""
    def identity(n: int) -> dict:
        return {"mode": "none", "stats": {"mean": [0.0] * n, "std": [1.0] * n, "min": [-1.0] * n, "max": [1.0] * n},
                "identity": True}

    path = atomic_write_json(Path(folder) / FILE, {
        "state": identity(state_dim), "action": identity(action_dim),
        "note": "identity statistics written by `thaw init` for an untrained policy: raw units pass through"})
    integrity.record(folder, [path])
    return path


def load_normalization(folder: str | Path) -> tuple[Normalizer, Normalizer, Path]:
    path = find_normalization(folder)
    if path is None:
        raise ThawError(f"no {FILE} in '{folder}': evaluation needs the training dataset's state/action "
                        "statistics (thaw train writes them into each checkpoint; thaw export copies them)")
    integrity.verify(path, folder, "normalization statistics")
    data = read_json_file(path, "normalization statistics")
    _check_finite(data, path)
    try:
        return (Normalizer(data["state"]["stats"], data["state"]["mode"], bool(data["state"].get("clip", False))),
                Normalizer(data["action"]["stats"], data["action"]["mode"], bool(data["action"].get("clip", False))),
                path)
    except (KeyError, TypeError, ValueError) as exc:
        raise ThawError(f"{path}: malformed normalisation statistics ({exc})") from None


def copy_normalization(source: str | Path, dest: str | Path) -> Path | None:
    path = find_normalization(source)
    if path is None:
        return None
    target = Path(dest) / FILE
    if path.resolve() != target.resolve():
        integrity.verify(path, source, "normalization statistics")
        shutil.copyfile(path, target)
        integrity.record(dest, [target])
    return target


def _check_finite(data, path: Path, where: str = "") -> None:
    """NaN or inf statistics turn every action into NaN (or a silent 0% record): refused at load."""
    if isinstance(data, dict):
        for k, v in data.items():
            _check_finite(v, path, f"{where}.{k}" if where else str(k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            _check_finite(v, path, f"{where}[{i}]")
    elif isinstance(data, float) and not math.isfinite(data):
        raise ThawError(f"normalization statistics '{path}': {where} is {data!r}, not a finite number; "
                        "recompute the dataset's statistics and retrain or restore the file")
