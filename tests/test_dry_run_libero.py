"""paper-main's distilled LIBERO cell as a dry run, evaluated through the real LIBERO client in
LIBERO's own environment (`thaw env libero`; .ci/libero builds it): the full 2 seeds x 2 slots
protocol, one task per suite so the opt-in job stays within minutes."""

from pathlib import Path

import pytest
import yaml
from dry_fixtures import paper_datasets
from sweep_fixtures import wait_all
from test_libero import _libero_ready

from harness.benchmarks import libero as registry
from harness.cli import main as thaw
from harness.results import iter_run_dirs, read_episodes, read_eval, read_run
from sweeps.spec import list_specs

pytestmark = pytest.mark.libero


def test_paper_main_libero_cell_dry_run_through_the_real_client(tmp_path, monkeypatch, capsys):
    python = _libero_ready()
    monkeypatch.chdir(tmp_path)
    paper_datasets(tmp_path)
    spec = yaml.safe_load(list_specs()["paper-main"].read_text())
    spec["exclude"] = [{"data.benchmark": "robocasa-gr1"}, {"align.weight": 0.0}]
    spec["set"] = {**(spec.get("set") or {}), "eval.client_python": str(python),
                   "eval.tasks": [f"{s}/0" for s in registry.SUITES]}
    (tmp_path / "paper-main.yaml").write_text(yaml.safe_dump(spec))
    root = tmp_path / "sweeps"
    assert thaw(["sweep", "launch", str(tmp_path / "paper-main.yaml"), "--dry-scale", "--root", str(root)]) == 0
    states = wait_all("paper-main-dry", root, timeout=3000, poll=5)
    assert {s["state"] for s in states.values()} == {"done"}, states
    runs = [d for d in iter_run_dirs(root / "results")]
    assert len(runs) == 4
    for d in runs:
        run, ev = read_run(d), read_eval(d)
        assert run.tags["dry_run"] == "1" and not run.tags.get("standin")  # the real client ran
        assert ev.complete and ev.benchmark == "libero" and ev.replan_every == registry.REPLAN
        rows = read_episodes(d)
        assert sorted({r["suite"] for r in rows}) == sorted(registry.SUITES) and len(rows) == 4
    with capsys.disabled():
        print("\nLIBERO dry-run evaluations:", sorted((read_eval(d).eval_seed, read_eval(d).device_slot) for d in runs))
    assert Path(root / "paper-main-dry.yaml").is_file()
