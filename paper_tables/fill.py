"""Run a table spec's queries against the results: every cell becomes a number with its n."""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from analysis.aggregate import run_scores, summarize
from analysis.filters import mask
from analysis.load import Results
from analysis.trials import wilson
from paper_tables.spec import Measured, Quoted, TableSpec, Text, Trials


@dataclass(frozen=True)
class Filled:
    kind: str  # "text", "quoted", "measured", "trials"
    text: str | None = None
    tex: str | None = None
    value: float | None = None
    std: float | None = None
    n: int = 0  # runs (measured) or trials
    required: int = 0
    paper: tuple[float, float | None] | None = None
    k: int | None = None
    ci: tuple[float, float] | None = None
    runs: tuple[str, ...] = ()

    @property
    def short(self) -> bool:
        """Our cell with fewer runs (trials) than the protocol asks for."""
        return self.kind in ("measured", "trials") and 0 < self.n < self.required

    @property
    def missing(self) -> bool:
        return self.value is None


@dataclass(frozen=True)
class FilledTable:
    spec: TableSpec
    cells: tuple[tuple[Filled, ...], ...]  # per row, per column after the name
    dry: bool = False  # filled from dry runs (shrunk sizes): every rendering says so

    @property
    def caption_note(self) -> str:
        return DRY_NOTE if self.dry else ""


# what a table filled from `thaw sweep launch --dry-scale` runs carries in its title
DRY_NOTE = "DRY RUN: shrunk models, steps and episodes; not results"


def dry_mask(table: pd.DataFrame) -> pd.Series:
    """Runs recorded as dry runs (tag dry_run, set by every cell of a --dry-scale sweep)."""
    if "tag.dry_run" not in table.columns:
        return pd.Series(False, index=table.index)
    return table["tag.dry_run"].astype(str).isin(("1", "True", "true"))


def scores_for(res: Results) -> pd.DataFrame:
    """Per-run scores joined to the run table (computed once and shared by all tables)."""
    scores = run_scores(res.episodes, res.evals)
    return res.evals.set_index("run_id").join(scores, how="left", rsuffix="_score")


def _measured(spec: TableSpec, row_filters, cell: Measured, table: pd.DataFrame, where) -> Filled:
    filters = [*spec.filters, *row_filters, *cell.filters, *where]
    keep = mask(table, filters, what=f"table {spec.id}")
    if spec.benchmark is not None:
        keep &= table["benchmark"] == spec.benchmark
    chosen = table[keep]
    values = chosen[cell.metric] if cell.metric in chosen.columns else pd.Series([], dtype=float)
    s = summarize(values)
    ids = tuple(chosen.index[values.notna()]) if len(values) else ()
    return Filled("measured", value=s.mean, std=s.std, n=s.n, required=spec.min_runs, paper=cell.paper, runs=ids)


def _trials(spec: TableSpec, cell: Trials, trials: pd.DataFrame) -> Filled:
    sel = trials[(trials["policy"] == cell.policy) & (trials["task"] == cell.task)
                 & (trials["platform"] == cell.platform)]
    n, k = len(sel), int(sel["success"].sum()) if len(sel) else 0
    if n == 0:
        return Filled("trials", required=spec.min_runs, paper=cell.paper)
    lo, hi = wilson(k, n)
    return Filled("trials", value=100.0 * k / n, n=n, k=k, required=spec.min_runs, paper=cell.paper,
                  ci=(100 * lo, 100 * hi))


def fill(spec: TableSpec, res: Results, scores: pd.DataFrame | None = None, where: tuple[str, ...] = (),
         dry_runs: bool = False) -> FilledTable:
    """Our rows from real runs only; with `dry_runs`, from dry runs only, and the table says so.
    The two never mix, so nothing from a dry run can fill a real row."""
    table = scores_for(res) if scores is None else scores
    dry = dry_mask(table)
    table = table[dry] if dry_runs else table[~dry]
    rows = []
    for row in spec.rows:
        out = []
        for cell in row.cells:
            if isinstance(cell, Text):
                out.append(Filled("text", text=cell.text, tex=cell.tex if cell.tex is not None else cell.text))
            elif isinstance(cell, Quoted):
                out.append(Filled("quoted", value=cell.value, std=cell.std))
            elif isinstance(cell, Measured):
                out.append(_measured(spec, row.filters, cell, table, where))
            elif isinstance(cell, Trials):
                out.append(_trials(spec, cell, res.trials))
            else:  # pragma: no cover - the spec types are closed
                raise TypeError(cell)
        rows.append(tuple(out))
    return FilledTable(spec, tuple(rows), dry=dry_runs)
