"""Pre-flight of every job shape, before anything is written: a plan whose jobs would fail inside the
job (a batch that does not divide across the ranks, more tasks than GPUs, an evaluation given less time
or memory than its episodes need) is refused in one line, on every backend, with nothing on disk."""

import pytest
import yaml
from dry_fixtures import paper_datasets
from sweep_fixtures import write_profile, write_spec

from harness.cli import main as thaw


def _refused(capsys, argv) -> str:
    assert thaw(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("resources, set_extra, message", [
    ({"train": {"tasks_per_node": 3}}, {"train.batch_size": 8, "train.per_device_batch": 2},
     "train.batch_size (8) must be a multiple of train.per_device_batch x world size (2 x 3)"),
    ({"train": {"tasks_per_node": 2, "nodes": 2}}, {"train.batch_size": 6, "train.per_device_batch": 1},
     "(1 x 4)"),
    ({"train": {"gpus": 2, "tasks_per_node": 4}}, {}, "4 tasks per node but 2 GPUs per node"),
])
def test_a_job_shape_that_would_fail_in_its_job_is_refused_before_anything_is_written(
        tmp_path, capsys, resources, set_extra, message):
    spec = write_spec(tmp_path, name="shape", axes={"train.seed": [0], "align.weight": [0.0]},
                      set_extra=set_extra, extra={"resources": resources})
    root = tmp_path / "root"
    for verb in ("plan", "launch"):
        line = _refused(capsys, ["sweep", verb, str(spec), "--profile", str(write_profile(tmp_path)),
                                 "--root", str(root)])
        assert "pre-flight: stage train, cell" in line and message in line, line
    assert not root.exists()


def test_an_evaluation_with_less_time_than_its_episodes_need_is_refused(tmp_path, capsys):
    spec = write_spec(tmp_path, name="budget", axes={"train.seed": [0], "align.weight": [0.0]},
                      set_extra={"data.benchmark": "robocasa-gr1", "eval.episodes_per_task": 20},
                      extra={"resources": {"eval": {"cpus": 16, "time_min": 30, "mem_gb": 24}}})
    line = _refused(capsys, ["sweep", "launch", str(spec), "--profile", str(write_profile(tmp_path)),
                             "--root", str(tmp_path / "root")])
    assert "stage eval" in line and "time_min=30 is below the 90 min" in line, line
    # the paper specs' own budgets pass (sized by the same rule)
    assert thaw(["sweep", "plan", "paper-students", "--profile", "slurm", "--root", str(tmp_path / "r2")]) == 0


def test_a_refused_dry_run_writes_neither_its_spec_nor_its_teachers(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    paper_datasets(tmp_path)
    profile = tmp_path / "short.yaml"
    profile.write_text(yaml.safe_dump({"name": "short", "backend": "local", "max_parallel": 2,
                                       # 2 tasks (the dry run's) on each of 3 nodes: 6 ranks
                                       "stages": {"train": {"nodes": 3}},
                                       "slots": {"a100": {}, "rtx5090": {}}}))
    root = tmp_path / "sweeps"
    line = _refused(capsys, ["sweep", "launch", "paper-main", "--dry-scale", "--profile", str(profile),
                             "--root", str(root)])
    assert "pre-flight: stage train" in line and "(2 x 6)" in line, line
    assert not root.exists() or not [p for p in root.rglob("*")], list(root.rglob("*"))
