"""Success rates the paper's way.

episode -> task success rate -> suite rate (mean of its task rates) -> the run's score;
then over the protocol's runs of a row: mean and sample standard deviation (ddof=1), with n.

- LIBERO: a run's score per suite, and its average is the mean of the four suite rates.
- RoboCasa-GR1: a run's score is the mean of its per-environment (task) rates.
Which benchmark averages which way, and its columns, is its record's (harness.benchmarks).
Rates are in percent. With equal episodes per task the two definitions coincide with pooling,
but with a shard missing they do not, which is why the order is fixed here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from harness.benchmarks.records import RECORDS
from harness.results import DDOF, mean_std


def task_rates(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (run, suite, task): episodes and success rate in percent."""
    g = episodes.groupby(["run_id", "suite", "task"], sort=False, observed=True)["success"]
    out = g.agg(n="size", rate="mean").reset_index()
    out["rate"] *= 100.0
    return out


def run_scores(episodes: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """One row per eval run: a column per suite, `avg` (the benchmark's definition), `tasks`, `episodes`.

    `avg` is NaN for a LIBERO run missing one of the four suites, so a partial run is never
    averaged into a table as if it were whole.
    """
    cols = ["avg", "tasks", "episodes"]
    if episodes.empty:
        return pd.DataFrame(columns=cols, index=pd.Index([], name="run_id"))
    tr = task_rates(episodes)
    suite = tr.groupby(["run_id", "suite"], sort=False, observed=True)["rate"].mean().unstack("suite")
    task_mean = tr.groupby("run_id", sort=False, observed=True)["rate"].mean()
    counts = tr.groupby("run_id", sort=False, observed=True).agg(tasks=("task", "size"), episodes=("n", "sum"))
    out = suite.join(counts)
    bench = runs.set_index("run_id")["benchmark"].reindex(out.index) if "benchmark" in runs else None
    out["avg"] = task_mean
    if bench is not None:
        for name, record in RECORDS.items():
            if record.score != "suite_mean":
                continue
            suites = record.columns
            rows = (bench == name).to_numpy()
            present = [s for s in suites if s in out.columns]
            if len(present) < len(suites):
                out.loc[rows, "avg"] = np.nan
            else:
                out.loc[rows, "avg"] = out.loc[rows, list(suites)].mean(axis=1, skipna=False)
    out.index.name = "run_id"
    return out


@dataclass(frozen=True)
class Summary:
    """Mean and sample std (ddof=1) over n runs; std is None when n < 2."""

    mean: float | None
    std: float | None
    n: int
    ddof: int = DDOF

    @property
    def missing(self) -> bool:
        return self.n == 0 or self.mean is None


def summarize(values) -> Summary:
    mean, std, n = mean_std(pd.Series(values, dtype=float).dropna())
    return Summary(mean, std, n)
