"""`thaw reproduce --compare-to DIR` on the published report (docs/reproduce-tiny/) and copies of it
that an adversary or a damaged disk changed: the same folder agrees, one flipped episode is named,
a damaged table is refused in one line, and another preset's report is refused before anything runs."""

import json
import shutil
from pathlib import Path

import pytest

from harness.errors import ThawError
from reproduce import compare

PUBLISHED = Path(__file__).resolve().parents[1] / "docs" / "reproduce-tiny"


@pytest.fixture
def copy(tmp_path) -> Path:
    folder = tmp_path / "copy"
    shutil.copytree(PUBLISHED, folder)
    return folder


def _edit_runs(folder: Path, line: int, edit) -> None:
    lines = (folder / compare.RUNS_CSV).read_text().splitlines()
    lines[line] = edit(lines[line])
    (folder / compare.RUNS_CSV).write_text("\n".join(lines) + "\n")


def test_the_published_report_agrees_with_itself_and_names_what_it_compared(copy):
    differences, runs = compare.compare_reports(copy, PUBLISHED)
    assert differences == [] and runs == len(compare.read_runs(PUBLISHED / compare.RUNS_CSV)) > 0
    assert compare.describe(differences, runs, PUBLISHED) == [
        f"compared with {PUBLISHED}: all {runs} protocol runs' episode outcomes and the teachers' figures are the same"]
    figures = compare.teacher_figures(PUBLISHED)
    assert figures["world model"].startswith("On ") and "probe: world-model teacher" in figures


def test_one_flipped_episode_is_named_with_both_outcomes(copy):
    def flip(row: str) -> str:
        *head, episodes, successes, outcomes = row.split(",")
        flipped = ("." if outcomes[0] == "x" else "x") + outcomes[1:]
        return ",".join([*head, episodes, str(flipped.count("x")), flipped])

    _edit_runs(copy, 1, flip)
    differences, _ = compare.compare_reports(copy, PUBLISHED)
    assert len(differences) == 1
    arm, seed, eval_seed, slot, perturbation, task = PUBLISHED.joinpath(compare.RUNS_CSV).read_text().splitlines()[1].split(",")[:6]
    assert differences[0].startswith(f"arm {arm}, train_seed {seed}, eval_seed {eval_seed}, device_slot {slot}, "
                                     f"perturbation {perturbation}, task {task}: ")
    assert "here (" in differences[0] and "published (" in differences[0]


def test_a_run_of_some_training_seeds_is_held_against_those_seeds_rows(copy):
    import pandas as pd

    runs = compare.read_runs(PUBLISHED / compare.RUNS_CSV)
    seed0 = runs[runs["train_seed"] == "0"]
    assert compare.compare_runs(seed0, runs) == []
    missing = compare.compare_runs(seed0.iloc[1:], runs)
    assert len(missing) == 1 and missing[0].endswith(": published, not run here")
    extra = seed0.iloc[:1].assign(task="open-drawer")
    assert compare.compare_runs(pd.concat([seed0, extra]), runs)[0].endswith(": run here, not in the published runs")


@pytest.mark.parametrize("damage, says", [
    (lambda row: row.replace(",16,", ",15,", 1), r"line 2: '15' episodes .* do not match its outcomes"),
    (lambda row: row[:-1] + "?", r"line 2: .* do not match its outcomes"),
    (lambda row: "arm,train_seed", r"lacks the column\(s\) eval_seed"),
])
def test_a_damaged_runs_table_is_refused_in_one_line(copy, damage, says):
    _edit_runs(copy, 1 if "line" in says else 0, damage)
    with pytest.raises(ThawError, match=says) as err:
        compare.compare_reports(copy, PUBLISHED)
    assert "\n" not in str(err.value)


def test_a_run_listed_twice_is_refused(copy):
    rows = (copy / compare.RUNS_CSV).read_text().splitlines()
    (copy / compare.RUNS_CSV).write_text("\n".join([*rows, rows[1]]) + "\n")
    with pytest.raises(ThawError, match="twice; the table is damaged"):
        compare.read_runs(copy / compare.RUNS_CSV)


def test_a_teacher_figure_that_differs_is_named_and_a_damaged_probe_refused(copy):
    probe = json.loads((copy / "probe.json").read_text())
    probe["scores"]["world-model teacher"]["rmse_mm"] += 1.0
    (copy / "probe.json").write_text(json.dumps(probe))
    differences, _ = compare.compare_reports(copy, PUBLISHED)
    assert len(differences) == 1 and differences[0].startswith("probe: world-model teacher: here '")
    (copy / "probe.json").write_text(json.dumps({"scores": {"world-model teacher": {"rmse_mm": "a lot"}}}))
    with pytest.raises(ThawError, match="probe result .* damaged"):
        compare.compare_reports(copy, PUBLISHED)


def test_another_presets_report_is_refused_before_anything_runs(tmp_path, capsys):
    from harness.cli import main

    out = tmp_path / "repro"
    assert main(["reproduce", "--quick", "--out", str(out), "--compare-to", str(PUBLISHED), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "is a reproduction of preset 'tiny', not 'quick': compare it with `thaw reproduce --preset tiny" in err
    assert not out.exists()
    compare.check_comparable("tiny", PUBLISHED)  # the published folder is the tiny preset's
    assert main(["reproduce", "--out", str(out), "--compare-to", str(PUBLISHED), "--publish", str(PUBLISHED)]) == 2
    assert "--publish and --compare-to name one folder" in capsys.readouterr().err
    assert not out.exists()
