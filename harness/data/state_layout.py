"""Named parts of a state or action vector (GR00T's meta/modality.json layout) and the sin-cos
state transform, shared by the dataset reader and the RoboCasa-GR1 client so that training and
evaluation build the same vector. numpy only: the client imports it in RoboCasa's environment.

    modality.json  {"state": {"left_arm": {"start": 0, "end": 7}, ...}, "action": {...}}
"""

from __future__ import annotations

import numpy as np

from harness.errors import ThawError, did_you_mean


def part_slices(layout: dict, parts, kind: str, where: str) -> list[slice]:
    """The column ranges of `parts`, in that order, from the `kind` ("state"/"action") layout."""
    table = (layout or {}).get(kind) or {}
    out = []
    for part in parts:
        if part not in table:
            raise ThawError(f"{where}: no {kind} part '{part}'{did_you_mean(part, table)}; "
                            f"its {kind} parts: {', '.join(table) or 'none (no meta/modality.json)'}")
        out.append(slice(int(table[part]["start"]), int(table[part]["end"])))
    return out


def select(vectors: np.ndarray, slices: list[slice]) -> np.ndarray:
    """[T, D] -> [T, sum of the parts' widths], the parts concatenated in order."""
    return np.concatenate([vectors[:, s] for s in slices], axis=1) if slices else vectors


def sin_cos(vectors: np.ndarray, widths: list[int]) -> np.ndarray:
    """[T, D] joint angles -> [T, 2D]: for each part of `widths`, its sin then its cos (GR00T's
    sin-cos state transform), so a joint's wrap-around at +-pi is continuous to the policy."""
    if sum(widths) != vectors.shape[1]:
        raise ThawError(f"sin-cos over parts of widths {widths} needs {sum(widths)} columns, got {vectors.shape[1]}")
    out, i = [], 0
    for n in widths:
        part = vectors[:, i:i + n].astype(np.float64)
        out += [np.sin(part), np.cos(part)]
        i += n
    return np.concatenate(out, axis=1).astype(np.float32)
