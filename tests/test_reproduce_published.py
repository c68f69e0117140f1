"""The published report (docs/reproduce-tiny/) is what `thaw reproduce` gives a newcomer.

Runs the default reproduction in full (tens of minutes on 2 cores), so it is slow-marked and left out of
the default and CI suites: run it on the machine and environment the report names
(`pytest -m slow tests/test_reproduce_published.py`). The figures a reader takes from the report are
compared, not the stage times (those are the machine's load, not the recipe's): the success-rate table,
what the run resolved, the world model against copying the present, and the probe.
"""

import re
from pathlib import Path

import pytest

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


@pytest.mark.slow
def test_the_published_report_is_what_a_rerun_gives(tmp_path):
    from harness.cli import main

    assert main(["reproduce", "--out", str(tmp_path / "repro"), "--no-progress"]) == 0
    rerun = figures((tmp_path / "repro" / "report" / "report.md").read_text())
    published = figures(PUBLISHED.read_text())
    assert rerun["rows"] == published["rows"]
    assert rerun["claims"] == published["claims"]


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
