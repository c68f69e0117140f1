"""Row filters as short strings, shared by table specs and the CLI's `--where`.

    "align.weight>0"   "align.weight=0"   "align.teacher=cosmos3-nano"
    "tag.study in main,teacher"   "align.layer in 8,1/3"   "checkpoint.source!=released"

`=`, `!=` and `in` compare as text (config values mix ints and strings, e.g. a layer is 8 or
"1/3"); `<`, `<=`, `>`, `>=` compare as numbers. A key no run has is an error that names it.
A tag that holds several values (a run shared by several sweeps' cells, harness.results.merged_tags)
matches `=` and `in` when one of its values does, and `!=` when none does.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import pandas as pd

from harness.errors import ThawError, did_you_mean

_PATTERN = re.compile(r"^\s*([A-Za-z0-9_.\-]+)\s*(!=|>=|<=|=|>|<|\s+in\s+)\s*(.*?)\s*$")


@dataclass(frozen=True)
class Filter:
    key: str
    op: str
    value: str

    def __str__(self) -> str:
        return f"{self.key} in {self.value}" if self.op == "in" else f"{self.key}{self.op}{self.value}"


def parse_filter(text: str) -> Filter:
    m = _PATTERN.match(text)
    if not m:
        raise ThawError(f"filter '{text}' must look like key=value, key>number or 'key in a,b'")
    key, op, value = m.group(1), m.group(2).strip(), m.group(3)
    if op in ("<", "<=", ">", ">="):
        try:
            float(value)
        except ValueError:
            raise ThawError(f"filter '{text}': {op} needs a number, got '{value}'") from None
    return Filter(key, op, value)


def _as_text(v) -> str:
    # Floats print as 0.5 / 0 (not 0.0) so "align.weight=0" matches a stored 0.0; None is "null".
    if v is None or (isinstance(v, float) and v != v):
        return "null"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _text(col: pd.Series) -> pd.Series:
    return col.map(_as_text)


def _tag_hits(col: pd.Series, wanted: set[str]) -> pd.Series:
    """Rows where the tag, or one of its values where it holds several, is in `wanted`."""
    return col.map(lambda v: any(_as_text(x) in wanted for x in (v if isinstance(v, tuple) else (v,)))).astype(bool)


def mask(frame: pd.DataFrame, filters: list[Filter | str], what: str = "filter") -> pd.Series:
    """Boolean mask of rows passing every filter; an unknown key raises ThawError naming it."""
    keep = pd.Series(True, index=frame.index)
    parsed = [parse_filter(f) if isinstance(f, str) else f for f in filters]  # bad syntax fails even on no rows
    for f in parsed:
        if f.key not in frame.columns:
            if frame.empty:
                return pd.Series(False, index=frame.index)
            known = sorted(str(c) for c in frame.columns if not str(c).startswith("device."))
            hint = did_you_mean(f.key, known)
            raise ThawError(f"{what} '{f}' names key '{f.key}', which no run in the results has{hint}")
        col = frame[f.key]
        if f.key.startswith("tag.") and f.op in ("=", "!=", "in"):
            wanted = {f.value} if f.op != "in" else {v.strip() for v in f.value.split(",")}
            hit = _tag_hits(col, wanted)
            keep &= ~hit if f.op == "!=" else hit
            continue
        if f.op in ("=", "!="):
            hit = _text(col) == f.value
            keep &= hit if f.op == "=" else ~hit
        elif f.op == "in":
            keep &= _text(col).isin([v.strip() for v in f.value.split(",")])
        else:
            num = pd.to_numeric(col, errors="coerce")
            x = float(f.value)
            keep &= {"<": num < x, "<=": num <= x, ">": num > x, ">=": num >= x}[f.op].fillna(False)
    return keep
