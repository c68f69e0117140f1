"""The Optuna search on the real single-host SLURM: trials are SLURM jobs, reporting to the journal."""

import json
import subprocess
from pathlib import Path

import pytest
from test_search import make_dataset, write_spec

from sweeps.profiles import load_profile
from sweeps.search.driver import run_search
from sweeps.search.report import load_study, report
from sweeps.search.spec import load_search_spec

pytestmark = pytest.mark.slurm
CLUSTER = Path(__file__).resolve().parents[1] / "sweeps" / "cluster"


@pytest.fixture(scope="module")
def cluster():
    if subprocess.run(["scontrol", "ping"], capture_output=True, text=True).returncode != 0:
        subprocess.run(["bash", str(CLUSTER / "start_slurm.sh")], check=True, timeout=300)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data") / "ds")


def test_study_on_slurm(cluster, dataset, tmp_path):
    spec = load_search_spec(write_spec(tmp_path, dataset, trials=8, workers=2, extra="pruner: none"))
    root = tmp_path / "root"
    run_search(spec, root, load_profile("slurm"), poll_s=1.0, timeout_s=800, log=lambda *_: None)
    study = load_study(root)
    assert [t.state.name for t in study.trials] == ["COMPLETE"] * 8
    for t in study.trials:
        summary = json.loads((root / "trials" / f"trial-{t.number:04d}" / "done.json").read_text())
        assert t.value == pytest.approx(summary["val_action_mse"])
    job_ids = [t.user_attrs.get("slurm_job_id") for t in study.trials]
    assert all(job_ids) and len(set(job_ids)) == 8  # each trial was its own SLURM job
    assert "best trial" in report(root, figure=False)
