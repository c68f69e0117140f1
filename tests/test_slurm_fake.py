"""The SLURM backend's logic against a fake SLURM (tests/fake_slurm.py), in seconds and in the default
suite: what launch submits and how (held arrays, aftercorr, release, the journal), status from squeue
and sacct, failure -> blocked -> retry, cancel, requeue, a failing queue, a refused sbatch, and golden
copies of the batch scripts of every job shape. The live-cluster tests (`-m slurm`) stay."""

import os
import re
from pathlib import Path

import pytest
from fake_slurm import FakeSlurm
from sweep_fixtures import write_spec

from harness.cli import main as thaw
from sweeps.graph import STANDIN_TARGETS
from sweeps.launch import cancel, find_manifest, launch, retry
from sweeps.state import node_states

GOLDEN = Path(__file__).parent / "golden" / "slurm"
UPDATE = os.environ.get("THAW_UPDATE_GOLDEN") == "1"  # rewrite the golden scripts after a deliberate change


@pytest.fixture
def fake(tmp_path, monkeypatch):
    return FakeSlurm(tmp_path / "fake").install(monkeypatch)


def _spec(tmp_path, name="fk", weights=(0.0, 0.5), seeds=(0, 1), slots=("a100", "rtx5090")):
    return write_spec(tmp_path, name=name, slots=slots, axes={"train.seed": [0, 1], "align.weight": list(weights)},
                      extra={"protocol": {"seeds": list(seeds), "device_slots": list(slots)}})


def _states(sweep, root):
    _, manifest = find_manifest(sweep, root)
    return manifest, node_states(manifest, root)


def _finish_stage(fake, manifest, stage, root):
    """Every node of `stage` succeeds: its done marker written, its job COMPLETED."""
    for key, node in manifest["nodes"].items():
        if node["stage"] == stage and key in manifest["jobs"]:
            result = {"run_id": key.replace("/", "-")} if stage == "eval" else None
            fake.finish(str(manifest["jobs"][key]["job_id"]), node["done_file"], result)


def test_launch_submits_held_arrays_lined_up_with_their_parents_and_releases_them(fake, tmp_path):
    root = tmp_path / "root"
    r = launch(_spec(tmp_path), "slurm", root, STANDIN_TARGETS)
    # 1 cache, 4 trainings, 16 evaluations, 4 aggregates
    assert len(r["submitted"]) == 25
    sbatch = [c for c in fake.calls("sbatch") if "--test-only" not in c]
    tests = [c for c in fake.calls("sbatch") if "--test-only" in c]
    assert len(tests) == 5  # pre-flight: one per job shape (cache, train, eval per slot, aggregate) ...
    jobs = fake.jobs()
    roles = sorted(j["name"].removeprefix("thaw-fk-").rsplit("-", 1)[0] for j in jobs.values())
    # ... then one call per stage, role and parent array: the cache; the trainings without it and those
    # reading it (2 arrays of 2); per (seed, slot) one eval array lined up with each training array;
    # the aggregates lined up with their evaluations
    evals = [f"eval-s{s}-{d}" for s in (0, 1) for d in ("a100", "rtx5090")]
    assert len(sbatch) == 13 and roles == sorted(["aggregate"] * 2 + ["cache"] + evals * 2 + ["train"] * 2), roles
    (cache_id,) = [i for i, j in jobs.items() if "-cache-" in j["name"]]
    trains = {i: j for i, j in jobs.items() if "-train-" in j["name"]}
    assert sorted(len(j["states"]) for j in trains.values()) == [2, 2]
    assert sorted(str(j["dependency"]) for j in trains.values()) == sorted(["None", f"afterok:{cache_id}"])
    for ev in jobs.values():
        if "-eval-" in ev["name"]:
            assert ev["dependency"] in {f"aftercorr:{t}" for t in trains} and len(ev["states"]) == 2, ev
    manifest, states = _states("fk", root)
    assert manifest["intents"] == {} and not Path(root / "fk" / "manifest.jobs.jsonl").exists()
    assert {s["state"] for s in states.values()} == {"pending"}
    # task i of every array is one cell's: train task i's evaluations are task i of each eval array
    for key, job in manifest["jobs"].items():
        if key.startswith("eval/"):
            (parent,) = manifest["nodes"][key]["deps"]
            assert str(job["job_id"]).partition("_")[2] == str(manifest["jobs"][parent]["job_id"]).partition("_")[2]
    # launching again submits nothing
    assert launch(_spec(tmp_path), "slurm", root, STANDIN_TARGETS)["submitted"] == []


def test_status_follows_the_queue_then_the_accounting(fake, tmp_path, capsys):
    root = tmp_path / "root"
    launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)
    manifest, _ = _states("fk", root)
    (train_key,) = [k for k in manifest["nodes"] if k.startswith("train/")][:1]
    train_job = str(manifest["jobs"][train_key]["job_id"])
    fake.set_state(train_job, "RUNNING")
    assert _states("fk", root)[1][train_key]["state"] == "running"
    fake.set_state(train_job, "REQUEUED")  # preempted and requeued by SLURM: still to come, not resubmitted
    assert _states("fk", root)[1][train_key]["state"] == "pending"
    assert launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)["submitted"] == []
    _finish_stage(fake, manifest, "train", root)  # gone from the queue, COMPLETED in sacct, marker written
    states = _states("fk", root)[1]
    assert all(s["state"] == "done" for k, s in states.items() if k.startswith("train/"))
    assert thaw(["sweep", "status", "fk", "--root", str(root)]) == 0
    assert "2 done" in capsys.readouterr().out


def test_a_failed_training_blocks_its_children_and_retry_resubmits_only_them(fake, tmp_path, capsys):
    root = tmp_path / "root"
    launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)
    manifest, _ = _states("fk", root)
    trains = sorted(k for k in manifest["nodes"] if k.startswith("train/"))
    bad, good = trains
    fake.finish(str(manifest["jobs"][good]["job_id"]), manifest["nodes"][good]["done_file"])
    fake.set_state(str(manifest["jobs"][bad]["job_id"]), "FAILED")  # aftercorr children leave the queue
    states = _states("fk", root)[1]
    assert states[bad]["state"] == "failed"
    bad_cell = manifest["nodes"][bad]["cells"][0]
    children = sorted(k for k, n in manifest["nodes"].items() if bad_cell in n["cells"] and k != bad)
    assert {states[k]["state"] for k in children} == {"blocked"}
    assert all(states[k]["state"] == "pending" for k, n in manifest["nodes"].items()
               if bad_cell not in n["cells"] and k not in (good,) and not k.startswith("cache/"))
    assert thaw(["sweep", "status", "fk", "--root", str(root)]) == 0
    assert f"FAILED {bad}" in capsys.readouterr().out
    before = len(fake.calls("sbatch"))
    r = retry("fk", root)
    assert sorted(r["retried"]) == sorted([bad, *children])
    assert sorted(r["submitted"]) == sorted([bad, *children])
    new = fake.calls("sbatch")[before:]
    assert [c for c in new if "--test-only" not in c]
    manifest, states = _states("fk", root)
    assert manifest["jobs"][bad]["attempt"] == 2 and {states[k]["state"] for k in [bad, *children]} == {"pending"}
    assert any(h["key"] == bad for h in manifest["history"])


def test_cancel_scancels_the_live_jobs_and_a_launch_after_it_submits_them_again(fake, tmp_path):
    root = tmp_path / "root"
    launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)
    manifest, states = _states("fk", root)
    live = sorted(str(s["job_id"]) for s in states.values())
    out = cancel("fk", root)
    assert sorted(out["cancelled"]) == live
    assert sorted(fake.calls("scancel")[-1][1:]) == live
    assert {s["state"] for s in _states("fk", root)[1].values()} == {"cancelled"}
    r = launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)
    assert len(r["submitted"]) == len(manifest["nodes"])


def test_a_queue_that_cannot_be_read_leaves_jobs_unknown_and_unsubmitted(fake, tmp_path):
    root = tmp_path / "root"
    launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)
    fake.fail("squeue", "error: slurm_load_jobs error: Socket timed out on send/recv operation")
    fake.fail("sacct", "error: Problem talking to the database")
    states = _states("fk", root)[1]
    assert {s["state"] for s in states.values()} == {"unknown"}
    assert launch(_spec(tmp_path, weights=(0.0,)), "slurm", root, STANDIN_TARGETS)["submitted"] == []
    fake.fail("squeue", None)  # the queue answers again: the jobs are where they were
    assert {s["state"] for s in _states("fk", root)[1].values()} == {"pending"}


def test_a_refusal_is_one_line_and_queues_nothing(fake, tmp_path, capsys):
    root = tmp_path / "root"
    fake.fail("sbatch-test", "error: Batch job submission failed: Requested node configuration is not available")
    assert thaw(["sweep", "launch", str(_spec(tmp_path)), "--profile", "slurm", "--root", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pre-flight: stage cache" in err[0] and "node configuration" in err[0], err
    assert fake.jobs() == {} and not (root / "fk" / "manifest.json").exists()
    # sbatch refusing what its test-only pass allowed: the calls made before it stay recorded
    fake.fail("sbatch-test", None)
    fake.fail("sbatch", "error: QOSMaxSubmitJobPerUserLimit")
    assert thaw(["sweep", "launch", str(_spec(tmp_path)), "--profile", "slurm", "--root", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()  # sbatch's own line (submitit passes it on), then ours
    assert "sbatch refused stage cache" in err[-1] and "QOSMaxSubmitJobPerUserLimit" in err[-1], err
    manifest, _ = _states("fk", root)
    assert manifest["jobs"] == {} and manifest["intents"] == {}


def _normalized(script: str, tmp_path: Path) -> str:
    """A batch script with what changes from run to run (paths, tokens, job ids, the python) replaced."""
    import sys

    text = script.replace(str(tmp_path), "<tmp>").replace(sys.executable, "<python>")
    text = re.sub(r"-[0-9a-f]{10}\b", "-<token>", text)
    return re.sub(r"/logs/\d+", "/logs/<job>", text)


def test_the_batch_scripts_of_every_job_shape_match_their_golden_copies(fake, tmp_path):
    """The scripts submitit writes for each job shape (held, dependency, array, partition, constraint,
    GRES, tasks) are what they were: a change to them is deliberate (THAW_UPDATE_GOLDEN=1 rewrites)."""
    root = tmp_path / "root"
    spec = write_spec(tmp_path, name="gold", slots=("a100", "rtx5090"),
                      axes={"train.seed": [0, 1], "align.weight": [0.5]},
                      extra={"protocol": {"seeds": [0], "device_slots": ["a100", "rtx5090"]},
                             "resources": {"train": {"gpus": 2, "time_min": 120}}},
                      set_extra={"train.batch_size": 8, "train.per_device_batch": 2})
    launch(spec, "slurm", root, STANDIN_TARGETS)
    seen = {}
    for job_id, job in fake.jobs().items():
        role = job["name"].removeprefix("thaw-gold-").rsplit("-", 1)[0]
        seen[role] = _normalized(fake.script(job_id), tmp_path)
    assert sorted(seen) == ["aggregate", "cache", "eval-s0-a100", "eval-s0-rtx5090", "train"]
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for role, text in seen.items():
        path = GOLDEN / f"{role}.sh"
        if UPDATE or not path.is_file():
            path.write_text(text)
        assert text == path.read_text(), f"{role}: the batch script changed (THAW_UPDATE_GOLDEN=1 to accept)"
    train = seen["train"]
    assert "#SBATCH --hold" in train and "#SBATCH --ntasks-per-node=2" in train and "--array=0-1" in train
    assert "#SBATCH --gpus-per-node=2" in train and "#SBATCH --dependency=afterok:" in train
    assert "#SBATCH --constraint=a100" in seen["eval-s0-a100"] and "aftercorr:" in seen["eval-s0-a100"]


def test_a_launcher_killed_mid_sbatch_leaves_a_held_job_that_status_adopts(fake, tmp_path, capsys):
    """sbatch queued the job but the launcher died before its id reached the journal: the job is held,
    the journal's intent names it, `status` adopts it, and a launch does not submit it twice."""
    import signal
    import subprocess
    import sys
    import time

    spec = write_spec(tmp_path, name="kill", slots=("a100",), axes={"align.weight": [0.0]},
                      extra={"protocol": {"seeds": [0], "device_slots": ["a100"]}})
    root = tmp_path / "root"
    fake.fail("sbatch-hang", "60")
    proc = subprocess.Popen([str(Path(sys.executable).parent / "thaw"), "sweep", "launch", str(spec), "--profile",
                             "slurm", "--root", str(root)], start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    end = time.time() + 60
    while not fake.jobs():
        assert proc.poll() is None and time.time() < end, proc.communicate()
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    fake.fail("sbatch-hang", None)
    (held,) = fake.jobs().values()
    assert held["held"] and "-train-" in held["name"]
    _, manifest = find_manifest("kill", root)
    assert manifest["jobs"] == {} and len(manifest["intents"]) == 1
    assert thaw(["sweep", "status", "kill", "--root", str(root)]) == 0
    _, manifest = find_manifest("kill", root)
    (tkey,) = [k for k in manifest["nodes"] if k.startswith("train/")]
    assert manifest["jobs"][tkey]["adopted"] and manifest["intents"] == {}
    r = launch(spec, "slurm", root, STANDIN_TARGETS)
    assert tkey not in r["submitted"] and len([j for j in fake.jobs().values() if "-train-" in j["name"]]) == 1
