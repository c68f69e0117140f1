"""The published report (docs/reproduce-tiny/) is what `thaw reproduce` gives a newcomer.

The full re-run takes about four hours on 2 cores and a re-run of one training seed about 30 minutes, so
both are slow-marked and left out of the default and CI suites (`pytest -m slow
tests/test_reproduce_published.py`). The preset caps the CPU's kernels at the report's (AVX2), so a CPU
with wider ones gives its figures too; one that cannot run them skips, saying so. The figures a reader
takes from the report are compared, not the stage times (those are the machine's load, not the
recipe's): the success-rate table, what the run resolved, the world model against copying the present,
and the probe."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from harness.kernels import LIMIT_VARIABLES

pytest.importorskip("robosuite")
pytest.importorskip("submitit")

PUBLISHED = Path(__file__).resolve().parents[1] / "docs" / "reproduce-tiny" / "report.md"


def figures(report: str) -> dict[str, object]:
    """The report's result lines: every table row but the stage table's, and every sentence that states
    a success rate, a difference with its interval, an MSE or a probe score."""
    stage_rows = re.search(r"## Stages\n(.*?)\n## ", report, re.S)
    stages = set(stage_rows.group(1).splitlines()) if stage_rows else set()
    rows = [line for line in report.splitlines() if line.startswith("| ") and line not in stages]
    claims = re.findall(r"[^.\n]*(?:points, 95%|MSE|R\^2|R²|half-width)[^\n]*", report)
    return {"rows": rows, "claims": claims}


def _same_kernels_or_skip() -> None:
    """The tiny preset caps its kernels at the report's (harness.kernels); a CPU that cannot run them
    cannot give its figures, and the test says so instead of failing for the CPU's sake."""
    from harness import kernels
    from reproduce import compare

    published = compare.report_kernels(PUBLISHED.parent)
    if published in kernels.LIMITS and kernels.cpu_has(published) is not False:
        return
    advice = compare.kernel_advice(published, compare.kernels_here(), {})
    if advice:
        pytest.skip(advice)


def _reproduce(*args: str) -> subprocess.CompletedProcess:
    """`thaw reproduce ARGS --compare-to docs/reproduce-tiny` as a user runs it: a fresh process, so that
    the preset caps its kernels before torch is imported, with no cap of this one's environment."""
    env = {k: v for k, v in os.environ.items() if k not in LIMIT_VARIABLES}
    return subprocess.run([sys.executable, "-m", "harness.cli", "reproduce", *args, "--compare-to",
                           str(PUBLISHED.parent), "--no-progress"], capture_output=True, text=True, env=env)


@pytest.mark.slow
def test_the_published_report_is_what_a_rerun_gives(tmp_path):
    _same_kernels_or_skip()
    done = _reproduce("--out", str(tmp_path / "repro"))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rerun = figures((tmp_path / "repro" / "report" / "report.md").read_text())
    published = figures(PUBLISHED.read_text())
    assert rerun["rows"] == published["rows"]
    assert rerun["claims"] == published["claims"]


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [(0,), (3,), (8, 12), (1,), (2, 4), (5,), (6, 7), (9, 10)],
                         ids=["seed0", "seed3", "seeds8+12", "seed1", "seeds2+4", "seed5", "seeds6+7", "seeds9+10"])
def test_a_fresh_reproduction_of_some_training_seeds_gives_their_published_runs(tmp_path, seeds):
    """The whole preset takes hours on 2 cores; its training seeds are independent of each other, so a
    fresh reproduction of a few of them (data, corpus, teachers and those seeds' three students: about
    30 minutes a seed here) checks the published runs of those seeds episode for episode (runs.csv), and
    the teachers' figures, which no seed changes, as `thaw reproduce --compare-to` does."""
    _same_kernels_or_skip()
    done = _reproduce("--out", str(tmp_path / "repro"), "--train-seeds", *map(str, seeds))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    runs = 3 * 2 * 3 * len(seeds)  # arms x eval seeds x tasks
    assert f"all {runs} protocol runs' episode outcomes and the teachers' figures are the same" in done.stdout


def test_the_published_runs_add_up_to_the_report_s_per_task_table():
    import pandas as pd

    from reproduce.compare import RUNS_CSV

    runs = pd.read_csv(PUBLISHED.parent / RUNS_CSV, dtype={"outcomes": str})
    assert (runs["outcomes"].str.len() == runs["episodes"]).all()
    assert (runs["outcomes"].str.count("x") == runs["successes"]).all()
    table = re.search(r"## Per-task success \(%\)\n\n\| task \| (.*?) \|\n\| ---.*?\n((?:\|.*\n)+)",
                      PUBLISHED.read_text())
    arms = table.group(1).split(" | ")
    sums = runs[runs["perturbation"] == "none"].groupby(["task", "arm"])[["successes", "episodes"]].sum()
    for line in table.group(2).strip().splitlines():
        task, *rates = [c.strip() for c in line.strip("|").split("|")]
        for arm, rate in zip(arms, rates, strict=True):
            row = sums.loc[(task, arm)]
            assert f"{100 * row['successes'] / row['episodes']:.1f}" == rate, (task, arm)


def test_the_comparison_reads_the_results_and_leaves_the_stage_times_out():
    report = PUBLISHED.read_text()
    got = figures(report)
    assert any(r.startswith("| baseline |") for r in got["rows"]) and not any(r.startswith("| demos |")
                                                                            for r in got["rows"])
    assert any("95% paired CI" in c for c in got["claims"]) and any("MSE" in c for c in got["claims"])
    slower = re.sub(r"^\| demos \| [\d.]+ \|$", "| demos | 999.9 |", report, flags=re.M)
    assert figures(slower) == got
    other = report.replace("| baseline | ", "| baseline | 9", 1)
    assert figures(other) != got
