"""Run a table spec's queries against the results: every cell becomes a number with its n."""

from __future__ import annotations

from dataclasses import dataclass, replace

import pandas as pd

from analysis import stats
from analysis.aggregate import run_scores, summarize
from analysis.filters import mask
from analysis.load import Results
from analysis.stats import PairedDiff
from analysis.trials import wilson
from harness.errors import ThawError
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
    episodes: int = 0  # measured: the episodes behind the cell (of its column's suite)
    scenes: int = 0  # ... and the distinct initial states they were played from
    vs: PairedDiff | None = None  # measured, with a baseline: the method interval of (this - baseline)
    against: str | None = None  # what the baseline is (a row name, or a column header)

    @property
    def significant(self) -> bool:
        """The method interval (two or more shared training seeds) of the difference excludes 0."""
        return self.vs is not None and self.vs.seeds >= 2 and (self.vs.low > 0 or self.vs.high < 0)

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
    counts: tuple[tuple[str, int, int, int], ...] = ()  # per row of ours: (name, runs, episodes, scenes)

    @property
    def caption_note(self) -> str:
        return DRY_NOTE if self.dry else ""

    @property
    def footnotes(self) -> list[str]:
        """What the table's marks mean and what its rows rest on (runs, episodes, distinct scenes)."""
        notes = []
        compared = [c for row in self.cells for c in row if c.against is not None]
        if compared:
            against = ", ".join(dict.fromkeys(c.against for c in compared))
            notes.append(f"{MARK}: the 95% method interval of the difference from {against} (hierarchical bootstrap: "
                         "training seeds, then matched episodes) excludes 0.")
            if any(c.vs is None or c.vs.seeds < 2 for c in compared if c.value is not None):
                notes.append("Compared cells with fewer than two training seeds shared with the baseline, or whose "
                             "runs do not pair one to one with its runs, carry no mark: they make no method claim.")
        if self.counts:
            notes.append("Our rows rest on: " + "; ".join(
                f"{name} {runs} runs, {episodes:,} episodes, {scenes:,} distinct scenes"
                for name, runs, episodes, scenes in self.counts) + ".")
        return notes


MARK = "*"  # a cell whose method interval against its baseline excludes 0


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


def _cell_episodes(res: Results, runs: tuple[str, ...], metric: str) -> pd.DataFrame:
    """The episodes behind a cell: its runs' episodes, of its column's suite (all for "avg"), with
    each run's training seed, eval seed and device slot (what the method interval pairs on)."""
    eps = res.episodes[res.episodes["run_id"].isin(runs)]
    if metric != "avg" and "suite" in eps.columns:
        eps = eps[eps["suite"] == metric]
    ev = res.evals[res.evals["run_id"].isin(runs)]
    seeds = ev["train.seed"] if "train.seed" in ev.columns else pd.Series(0, index=ev.index)
    info = ev[["run_id", "eval_seed", "device_slot"]].assign(train_seed=seeds.astype(str))
    return eps.drop(columns=[c for c in ("eval_seed", "device_slot", "train_seed") if c in eps.columns]).merge(
        info, on="run_id")


def _with_counts(cell: Filled, res: Results, metric: str) -> Filled:
    if not cell.runs:
        return cell
    eps = res.episodes[res.episodes["run_id"].isin(cell.runs)]  # counts need no run columns: no merge
    if metric != "avg" and "suite" in eps.columns:
        eps = eps[eps["suite"] == metric]
    return replace(cell, episodes=len(eps), scenes=stats.scenes(eps))


def _versus(res: Results, cell: Filled, base: Filled, metric: str, label: str) -> Filled:
    """The cell with the method interval of (cell - baseline): training seeds, then matched episodes
    (analysis.stats.method_bootstrap); with one shared seed it is about the checkpoints only and
    never marks a cell."""
    if not cell.runs or not base.runs:
        return cell
    arms = [_cell_episodes(res, runs, metric) for runs in (base.runs, cell.runs)]
    key = ["train_seed", *stats.KEYS]
    if any(arm.duplicated(key).any() for arm in arms):
        # two runs of one arm on the same (training seed, eval seed, device, scene): which of them an
        # episode of the other arm is paired with is undefined, so no interval is claimed
        return replace(cell, against=label)
    try:
        vs = stats.method_bootstrap(*arms)
    except ThawError:  # no matched episodes: evaluated under another protocol, nothing to pair
        return replace(cell, against=label)
    return replace(cell, vs=vs, against=label)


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
        rows.append(out)
    names = {row.name: i for i, row in enumerate(spec.rows)}
    for i, row in enumerate(spec.rows):
        for j, cell in enumerate(row.cells):
            if not isinstance(cell, Measured):
                continue
            rows[i][j] = _with_counts(rows[i][j], res, cell.metric)
            if cell.against is not None:
                label = spec.columns[1 + cell.against].header
                rows[i][j] = _versus(res, rows[i][j], rows[i][cell.against], cell.metric, label)
            elif row.against is not None:
                rows[i][j] = _versus(res, rows[i][j], rows[names[row.against]][j], cell.metric, row.against)
    counts = []
    for row, out in zip(spec.rows, rows, strict=True):
        runs = tuple(dict.fromkeys(r for c in out if c.kind == "measured" for r in c.runs))
        if runs:
            eps = res.episodes[res.episodes["run_id"].isin(runs)]
            counts.append((row.name, len(runs), len(eps), stats.scenes(eps)))
    return FilledTable(spec, tuple(tuple(r) for r in rows), dry=dry_runs, counts=tuple(counts))
