"""`thaw sweep launch paper-main --dry-scale --profile slurm` on the SLURM test cluster: the same dry
run as tests/test_dry_run.py, every stage an sbatch job; evaluation slots routed to node-a100 /
node-rtx5090, read back from what the SLURM jobs recorded (their node and job id)."""

import json
import subprocess
from pathlib import Path

import pytest
from dry_fixtures import check_dry_run, paper_datasets
from sweep_fixtures import wait_all

from harness.cli import main as thaw
from sweeps.launch import find_manifest

pytestmark = pytest.mark.slurm
CLUSTER = Path(__file__).resolve().parents[1] / "sweeps" / "cluster"


def test_paper_main_dry_run_on_slurm_routes_the_device_slots(tmp_path, monkeypatch, capsys):
    if subprocess.run(["scontrol", "ping"], capture_output=True, text=True).returncode != 0:
        subprocess.run(["bash", str(CLUSTER / "start_slurm.sh")], check=True, timeout=300)
    monkeypatch.chdir(tmp_path)
    paper_datasets(tmp_path)
    root = tmp_path / "sweeps"
    assert thaw(["sweep", "launch", "paper-main", "--dry-scale", "--profile", "slurm", "--root", str(root)]) == 0
    assert "submitted 26 to slurm" in capsys.readouterr().out
    states = wait_all("paper-main-dry", root, timeout=600)
    assert {s["state"] for s in states.values()} == {"done"}, states
    ran = check_dry_run(root)
    assert all(node == f"node-{slot}" for (_, _, slot), node in ran.items()), ran
    # the SLURM job that ran each evaluation is the one the launcher submitted for it
    _, manifest = find_manifest("paper-main-dry", root)
    for key, node in manifest["nodes"].items():
        if node["stage"] != "eval":
            continue
        done = json.loads(Path(node["done_file"]).read_text())
        submitted = str(manifest["jobs"][key]["job_id"])
        ran_as = f"{done['array_job']}_{done['array_task']}" if done.get("array_job") else done["job_id"]
        assert submitted == ran_as, (key, submitted, done)
        assert done["node"] == f"node-{node['slot']}", (key, done)
    with capsys.disabled():
        print("\ndry-run slot -> node (SLURM):", sorted({(slot, n) for (_, _, slot), n in ran.items()}))
