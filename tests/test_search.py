"""Optuna search: specs checked up front, trials as submitit jobs, pruning, a killed driver resumed."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("optuna")
pytest.importorskip("submitit")

from harness.data.episode import Episode  # noqa: E402
from harness.data.lerobot_write import write_lerobot_v3  # noqa: E402
from harness.errors import ThawError  # noqa: E402
from sweeps.profiles import load_profile  # noqa: E402
from sweeps.search.driver import run_search  # noqa: E402
from sweeps.search.report import load_study, report  # noqa: E402
from sweeps.search.spec import load_search_spec  # noqa: E402


def make_dataset(root):
    """8 short episodes in LeRobot v3.0 (images stored in parquet), dims of the tiny preset."""
    rng = np.random.default_rng(0)
    eps = [Episode(instruction=f"pick up cube {i % 2}", state=rng.normal(size=(6, 9)).astype(np.float32),
                   action=rng.uniform(-1, 1, size=(6, 7)).astype(np.float32),
                   images={c: rng.integers(0, 256, (6, 64, 64, 3), dtype=np.uint8) for c in ("agentview", "wrist")})
           for i in range(8)]
    write_lerobot_v3(root, eps, fps=20, storage="image")
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data") / "ds")


def write_spec(tmp_path, dataset, trials=4, workers=2, extra="", space=None):
    space = space or """  train.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  model.head.hidden: {type: categorical, choices: [32, 64]}"""
    path = tmp_path / "spec.yaml"
    path.write_text(f"""name: t
preset: tiny
overrides: [align.weight=0, train.steps=8, train.batch_size=4, train.per_device_batch=4, train.val_fraction=0.25,
            train.val_every=4, train.val_samples=4, train.checkpoint_every=4, track.wandb=disabled,
            data.dataset={dataset}]
space:
{space}
trials: {trials}
workers: {workers}
{extra}
""")
    return path


def test_bad_specs_are_refused_before_anything_runs(tmp_path, dataset):
    with pytest.raises(ThawError, match="unknown config key 'align.weigth' \\(did you mean 'align.weight'\\?\\)"):
        load_search_spec(write_spec(tmp_path, dataset, space="  align.weigth: {type: float, low: 0.1, high: 1}"))
    with pytest.raises(ThawError, match="log-scale, so low must be > 0"):
        load_search_spec(write_spec(tmp_path, dataset, space="  train.lr: {type: float, low: 0, high: 1, log: true}"))
    with pytest.raises(ThawError, match="sampler must be one of"):
        load_search_spec(write_spec(tmp_path, dataset, extra="sampler: tpee"))
    assert not (tmp_path / "root").exists()


def test_shipped_search_spec_loads():
    spec = load_search_spec("tiny-lambda")
    assert spec.trials == 8 and spec.workers == 2 and {p.key for p in spec.space} >= {"train.lr"}


@pytest.mark.slow  # 20-40 s: .ci/run runs it in its slow group
def test_study_with_two_workers_pruning_and_results(tmp_path, dataset):
    spec = load_search_spec(write_spec(tmp_path, dataset, trials=4, workers=2, extra="pruner: median"))
    root = tmp_path / "root"
    run_search(spec, root, load_profile("local"), poll_s=0.2, timeout_s=600, log=lambda *_: None)
    study = load_study(root)
    states = [t.state.name for t in study.trials]
    assert len(states) == 4 and all(s in ("COMPLETE", "PRUNED") for s in states)
    for t in study.trials:
        run = root / "trials" / f"trial-{t.number:04d}"
        summary = json.loads((run / "done.json").read_text())
        if t.state.name == "PRUNED":
            assert summary["stopped_early"] and summary["steps"] < 8
        else:
            assert summary["steps"] == 8 and t.value == pytest.approx(summary["val_action_mse"])
        assert t.intermediate_values  # reported from inside the trial process
        assert t.user_attrs["slurm_job_id"] is None and t.user_attrs["run_dir"] == str(run)
        rec = json.loads((root / "results" / f"train-t-trial-{t.number:04d}" / "run.json").read_text())
        assert rec["tags"] == {"study": "t", "trial": t.number, "search": "t"}
    text = report(root)
    assert "best trial" in text and (root / "history.png").stat().st_size > 1000


@pytest.mark.slow
def test_killed_driver_continues_without_duplicate_trials(tmp_path, dataset):
    spec_path = write_spec(tmp_path, dataset, trials=4, workers=2, extra="pruner: none")
    root = tmp_path / "root"
    cmd = [sys.executable, "-m", "harness.cli", "search", str(spec_path), "--root", str(root)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and not list((root / "trials").glob("*/checkpoints/step_*")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and the trials it started
    proc.wait()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    study = load_study(root)
    assert sum(t.state.name == "COMPLETE" for t in study.trials) == 4
    assert len(study.trials) == 4  # nothing asked twice
    assert sorted(p.name for p in (root / "trials").iterdir()) == [f"trial-{n:04d}" for n in range(4)]


def test_local_trials_get_the_profiles_train_time_limit(tmp_path):
    import functools

    from sweeps.search.driver import make_executor

    # submitit's LocalExecutor alone gives 2 minutes and signals a trial at 90 s
    assert make_executor(load_profile("local"), tmp_path / "a").parameters["timeout_min"] == 60
    prof = tmp_path / "p.yaml"
    prof.write_text("name: p\nbackend: local\nstages:\n  train: {cpus: 1, time_min: 7}\n")
    ex = make_executor(load_profile(str(prof)), tmp_path / "b")
    assert ex.parameters["timeout_min"] == 7
    # and it reaches the process that runs the trial
    assert ex.submit(functools.partial(os.getenv, "SUBMITIT_LOCAL_TIMEOUT_S")).result() == str(7 * 60)


@pytest.mark.slow
def test_trial_longer_than_submitits_local_default_completes(tmp_path, dataset):
    """A trial held 100 s (past the 90 s at which LocalExecutor's default limit signals) then trained."""
    import fcntl
    import threading

    spec = load_search_spec(write_spec(tmp_path, dataset, trials=1, workers=1, extra="pruner: none"))
    root = tmp_path / "root"
    run = root / "trials" / "trial-0000"
    run.mkdir(parents=True)
    # the trial job waits on its run folder's lock (no CPU burnt) until this test lets go
    lock = open(run / ".lock", "w")
    fcntl.flock(lock, fcntl.LOCK_EX)
    threading.Timer(100, lock.close).start()
    t0 = time.time()
    run_search(spec, root, load_profile("local"), poll_s=0.5, timeout_s=400, log=lambda *_: None)
    assert time.time() - t0 > 100
    study = load_study(root)
    assert [t.state.name for t in study.trials] == ["COMPLETE"]
    logs = "".join(p.read_text(errors="replace") for p in (root / "submitit").rglob("*.err"))
    assert "timed-out" not in logs and "timed out" not in logs
