"""`thaw reproduce --quick`: every stage of the recipe end to end, then a re-run that does nothing."""

import json
import re

import pytest

pytest.importorskip("robosuite")
pytest.importorskip("submitit")


def test_reproduce_quick_end_to_end(tmp_path, capsys):
    from harness.cli import main

    out = tmp_path / "repro"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    stages = json.loads((out / "stages.json").read_text())
    assert set(stages) == {"demos", "teachers", "sweep", "perturbed", "analysis"}
    assert all(s["done"] and s["seconds"] > 0 for s in stages.values())

    report = (out / "report" / "report.md").read_text()
    rows = re.findall(r"^\| (baseline|distilled-wm|distilled-control)( \(camera\))? \| ([^|]+) \| (\d+) \| 1 \| (\d+) \|$",
                      report, re.M)
    assert len(rows) == 6, report
    for _, _, sr, n, episodes in rows:
        assert int(n) >= 1 and int(episodes) >= 1  # n stated, with the episodes behind it
        mean = float(sr.split()[0])
        assert 0.0 <= mean <= 100.0
    assert report.count("paired bootstrap CI") == 4
    html = (out / "report" / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 1
    curves = out / "report" / "figures" / "training_curves.png"
    assert curves.stat().st_size > 10_000
    assert (out / "report" / "tables" / "table_I.tex").is_file()

    capsys.readouterr()
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    again = capsys.readouterr().out
    assert again.count("already done") == 5
