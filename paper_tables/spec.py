"""What a paper table is, as data: columns, quoted rows, our rows and the queries that fill them.

A spec never computes anything; `paper_tables.fill` runs its queries against the results and
`paper_tables.render` writes it out. Quoted numbers and citation keys are copied cell for cell
from the paper's .tex (a test compares them against it).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Column:
    header: str  # plain text, for Markdown and CSV
    header_tex: str  # as in the paper
    numeric: bool = True
    bold_best: bool = True  # bold the highest number of this column


@dataclass(frozen=True)
class Text:
    """A fixed cell (a size, a teacher's family)."""

    text: str
    tex: str | None = None  # LaTeX if it differs from the text


@dataclass(frozen=True)
class Quoted:
    """A number quoted from another paper (or from ours, for a row we do not re-run)."""

    value: float | None  # None: "--" in the paper
    std: float | None = None


@dataclass(frozen=True)
class Measured:
    """A cell filled from our evaluation runs: the mean and std of `metric` over matching runs.

    metric: a suite name (a LIBERO column) or "avg" (the benchmark's average).
    filters: added to the row's filters (`analysis.filters` syntax).
    paper: the paper's reported (mean, std) for this cell, shown beside ours.
    against: the baseline cell of the same row (Table II's with vs without); `Row.against` names a
    baseline row instead. A cell compared with a baseline is marked where the method interval of
    the difference excludes 0 (paper_tables.fill).
    """

    metric: str
    filters: tuple[str, ...] = ()
    paper: tuple[float, float | None] | None = None
    against: int | None = None  # index in the row's cells of the baseline cell it is compared with


@dataclass(frozen=True)
class Trials:
    """A real-robot cell: success % over the recorded trials of (policy, task, platform)."""

    policy: str
    task: str
    platform: str
    paper: tuple[float, float | None] | None = None  # (rate %, None)
    paper_trials: int = 30


Cell = Text | Quoted | Measured | Trials


@dataclass(frozen=True)
class Row:
    name: str
    name_tex: str
    cells: tuple[Cell, ...]  # one per column after the first (the name column)
    cite: str | None = None
    filters: tuple[str, ...] = ()  # apply to every Measured cell of the row
    rule_before: bool = False  # \midrule above this row
    group: str | None = None  # an italic group heading above this row (after the rule), LaTeX
    against: str | None = None  # the row (by name) its measured cells are compared with, column by column

    @property
    def ours(self) -> bool:
        return any(isinstance(c, Measured | Trials) for c in self.cells)


@dataclass(frozen=True)
class TableSpec:
    id: str  # "I" .. "VI"
    label: str  # the paper's \label
    title: str
    columns: tuple[Column, ...]  # the first is the row-name column
    rows: tuple[Row, ...]
    colspec: str
    min_runs: int = 4  # fewer runs than this and a cell says so
    benchmark: str | None = None
    filters: tuple[str, ...] = ()  # apply to every Measured cell of the table
    header_tex: tuple[str, ...] = field(default=())  # raw header lines, when one line is not enough
    note: str = ""

    def __post_init__(self) -> None:
        names = {row.name for row in self.rows}
        for row in self.rows:
            if len(row.cells) != len(self.columns) - 1:
                raise ValueError(f"table {self.id} row {row.name!r}: {len(row.cells)} cells for "
                                 f"{len(self.columns) - 1} columns")
            if row.against is not None and row.against not in names:
                raise ValueError(f"table {self.id} row {row.name!r}: compared with unknown row {row.against!r}")
            for cell in row.cells:
                if isinstance(cell, Measured) and cell.against is not None and not (
                        0 <= cell.against < len(row.cells) and isinstance(row.cells[cell.against], Measured)):
                    raise ValueError(f"table {self.id} row {row.name!r}: a cell's baseline must be a measured "
                                     "cell of the row")
