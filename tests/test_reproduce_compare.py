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


def _flip(row: str) -> str:
    """A runs.csv row with its first episode's outcome flipped (and its success count kept true)."""
    *head, episodes, successes, outcomes = row.split(",")
    flipped = ("." if outcomes[0] == "x" else "x") + outcomes[1:]
    return ",".join([*head, episodes, str(flipped.count("x")), flipped])


def test_one_flipped_episode_is_named_with_both_outcomes(copy):
    _edit_runs(copy, 1, _flip)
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


def test_the_published_report_names_its_kernels_and_a_run_on_other_kernels_is_told_why_before_it_runs():
    assert compare.report_kernels(PUBLISHED) == "AVX2"
    assert compare.kernel_advice("AVX2", "AVX2", {}) is None
    advice = compare.kernel_advice("AVX2", "AVX512", {})
    assert "\n" not in advice and "ran torch's CPU kernels AVX2 and this machine runs AVX512" in advice
    assert "ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2 ONEDNN_MAX_CPU_ISA=AVX2" in advice
    assert compare.kernel_advice("AVX512", "AVX2", {}).endswith("this CPU cannot run them")
    assert compare.kernel_advice("DEFAULT", "AVX512", {}).endswith("for that reason alone")  # no limit measured
    # torch's variable alone: the matrix products' libraries still dispatch on the CPU
    assert "MKL_ENABLE_INSTRUCTIONS" in compare.kernel_advice("AVX2", "AVX2", {"ATEN_CPU_CAPABILITY": "avx2"})
    limited = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
    assert compare.kernel_advice("AVX2", "AVX2", limited) is None
    assert compare.kernel_advice(None, "AVX512", {}) is None  # a report without an Environment line
    assert compare.kernels_here()  # torch's own name for this machine's kernels ("AVX2", "AVX512", "DEFAULT", ...)


def test_runs_made_on_other_kernels_lead_with_the_environment(copy):
    report = copy / "report.md"
    report.write_text(report.read_text().replace("torch's CPU kernels: AVX2", "torch's CPU kernels: AVX512"))
    assert compare.compare_reports(copy, PUBLISHED)[0] == []  # same runs: nothing to explain
    _edit_runs(copy, 1, _flip)
    differences, _ = compare.compare_reports(copy, PUBLISHED)
    assert differences[0].startswith("environment: torch's CPU kernels AVX512 here, AVX2 published")
    assert len(differences) == 2 and differences[1].startswith("arm ")


def test_the_kernel_note_is_printed_before_the_reproduction_runs(monkeypatch, tmp_path, capsys):
    from harness.cli import main
    from reproduce.app import Reproduction

    def run(self, **kwargs):
        print("stages would run now")
        raise SystemExit(0)

    monkeypatch.setattr(compare, "kernels_here", lambda: "AVX512")
    monkeypatch.setattr(Reproduction, "run", run)
    with pytest.raises(SystemExit):
        main(["reproduce", "--out", str(tmp_path / "r"), "--train-seeds", "3", "--compare-to", str(PUBLISHED)])
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("note: the published report ran torch's CPU kernels AVX2 and this machine runs AVX512")
    assert out[1] == "stages would run now"


def test_the_environment_line_names_the_caps_and_still_gives_torch_s_kernels(tmp_path):
    import pandas as pd

    from reproduce.app import environment_summary

    caps = "ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2 ONEDNN_MAX_CPU_ISA=AVX2"
    evals = pd.DataFrame({"device.cpu": ["AMD EPYC"] * 2, "device.cpu_capability": ["AVX2"] * 2,
                          "device.cpu_limits": [caps] * 2, "device.renderer": ["llvmpipe"] * 2})
    line = environment_summary(evals)
    assert f"(torch's CPU kernels: AVX2; capped by {caps}; renderer llvmpipe)" in line
    (tmp_path / "report.md").write_text(line + "\n")
    assert compare.report_kernels(tmp_path) == "AVX2"
    # no cap set (None in every record), or records from before caps were kept: the line as before
    for frame in (evals.assign(**{"device.cpu_limits": [None, None]}), evals.drop(columns="device.cpu_limits")):
        assert "(torch's CPU kernels: AVX2; renderer llvmpipe)" in environment_summary(frame)
