"""`thaw sweep launch paper-main --dry-scale` on the local profile: the paper's sweep end to end at
the paper's shapes (LIBERO- and GR1-layout datasets, tiny same-family students, tiny teachers with
the paper's D_t, the 2 x 2 protocol), evaluated through the benchmark's client where its environment
exists and a recorded stand-in where not; tables read its runs only when asked, and then say so."""

import pytest
from dry_fixtures import check_dry_run, paper_datasets
from sweep_fixtures import wait_all

from harness.cli import main as thaw


@pytest.mark.slow  # about a minute: .ci/run runs it in its slow group
def test_paper_main_dry_run_on_the_local_profile(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    paper_datasets(tmp_path)
    root = tmp_path / "sweeps"
    assert thaw(["sweep", "launch", "paper-main", "--dry-scale", "--root", str(root)]) == 0
    assert "sweep paper-main-dry: 4 cells, 26 jobs" in capsys.readouterr().out
    states = wait_all("paper-main-dry", root, timeout=400)
    assert {s["state"] for s in states.values()} == {"done"}, states
    ran = check_dry_run(root)
    logs = root / "paper-main-dry" / "logs"
    jobs = [d for d in logs.iterdir() if d.is_dir()]
    assert not (logs / "%j").exists() and len(jobs) == 26 and all(d.name.isdigit() for d in jobs)  # no pattern left
    with capsys.disabled():
        print("\ndry-run evaluations ran on:", sorted(set(ran.values())))
    # a relaunch finds everything done and submits nothing
    assert thaw(["sweep", "launch", "paper-main", "--dry-scale", "--root", str(root)]) == 0
    assert "submitted 0" in capsys.readouterr().out

    # tables: dry runs never fill a real row; asked for, they fill it and the table says so
    assert thaw(["tables", "--results", str(root / "results"), "--out", "real", "--table", "I", "--table", "II"]) == 0
    real = (tmp_path / "real" / "table_I.md").read_text()
    assert "DRY RUN" not in real and "| Ours | 0.8B | -- (no runs)" in real
    assert thaw(["tables", "--results", str(root / "results"), "--out", "dry", "--dry-runs", "--table", "I",
                 "--table", "II"]) == 0
    for table in ("I", "II"):
        md = (tmp_path / "dry" / f"table_{table}.md").read_text()
        # the local profile's two slots are one machine: its 4 protocol runs are 2 replicates
        assert "DRY RUN" in md.splitlines()[0] and "(n=2 of 4)" in md
        assert "DRY RUN" in (tmp_path / "dry" / f"table_{table}.tex").read_text()


def test_dry_run_without_the_dataset_says_where_it_looked(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert thaw(["sweep", "plan", "paper-main", "--dry-scale", "--root", str(tmp_path / "sweeps")]) == 2
    err = capsys.readouterr().err
    assert "reads its libero dataset from 'datasets/libero', which does not exist" in err and len(err.splitlines()) == 1
