"""The sweep engine on the real single-host SLURM (sweeps/cluster/start_slurm.sh; .ci/run starts it).

A 4-cell tiny sweep runs cache -> train (real harness jobs) -> 2 seeds x 2 slots evaluation ->
aggregate; slot a100 must have run on node-a100 and rtx5090 on node-rtx5090 (read from the
records); the same sweep on the local profile gives the same records minus the device; a
training job sent a preemption signal is requeued and resumes from its checkpoint.
Evaluation is the stand-in (sweeps.standins.StandInEval): real rollouts need the simulator.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from sweep_fixtures import wait_all, write_profile, write_spec

from harness.results import iter_run_dirs, read_episodes, read_eval, read_run
from sweeps.graph import STANDIN_TARGETS
from sweeps.launch import find_manifest, launch
from sweeps.manifest import read_manifest

pytestmark = pytest.mark.slurm
CLUSTER = Path(__file__).resolve().parents[1] / "sweeps" / "cluster"
REAL = {"eval": STANDIN_TARGETS["eval"]}  # real cache and training, stand-in evaluation
STANDINS = dict(STANDIN_TARGETS)


@pytest.fixture(scope="module")
def cluster():
    if subprocess.run(["scontrol", "ping"], capture_output=True, text=True).returncode != 0:
        subprocess.run(["bash", str(CLUSTER / "start_slurm.sh")], check=True, timeout=300)
    out = subprocess.run(["sinfo", "-h", "-N", "-o", "%N"], capture_output=True, text=True, check=True).stdout
    assert {"node-a100", "node-rtx5090"} <= set(out.split()), out


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """A tiny LeRobot dataset and a random-weight tiny Cosmos3-Nano-layout teacher, made here."""
    from harness.data.episode import Episode
    from harness.data.lerobot_write import write_lerobot_v3
    from harness.teachers.tiny import save_tiny_teacher

    folder = tmp_path_factory.mktemp("assets")
    rng = np.random.default_rng(0)
    eps = [Episode(f"task {i % 2}", rng.normal(size=(n, 9)).astype(np.float32), rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                   {v: rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
           for i, n in enumerate((12, 10))]
    write_lerobot_v3(folder / "ds", eps, fps=20, storage="image")
    save_tiny_teacher("cosmos3-nano", folder / "teacher", image_size=64)
    return folder


def _spec(tmp, assets, name, steps=4, every=2, axes=None):
    return write_spec(tmp, name=name, dataset=assets / "ds", steps=steps, teacher=assets / "teacher", axes=axes,
                      set_extra={"train.checkpoint_every": every, "train.log_every": 1, "track.wandb": "disabled"})


def _comparable(root: Path) -> dict:
    """Eval records with what may differ between backends removed (device, paths)."""
    out = {}
    for d in iter_run_dirs(root / "results"):
        run, ev = read_run(d), read_eval(d)
        cfg = json.loads(json.dumps(run.config))
        cfg.pop("out_dir")
        cfg["align"].pop("cache")
        out[run.run_id] = {"config": cfg, "tags": run.tags, "checkpoint": {k: v for k, v in run.checkpoint.items()
                                                                              if k != "path"},
                           "eval": {k: v for k, v in ev.__dict__.items() if k != "device"},
                           "episodes": read_episodes(d)}
    return out


def test_tiny_sweep_end_to_end_on_slurm_routes_slots_and_matches_local(cluster, assets, tmp_path):
    spec = _spec(tmp_path, assets, "e2e")
    root = tmp_path / "slurm"
    t0 = time.time()
    r = launch(spec, "slurm", root, REAL)
    assert len(r["submitted"]) == 25 and time.time() - t0 < 60  # submit-and-exit
    again = launch(spec, "slurm", root, REAL)
    assert again["submitted"] == []  # launch twice submits nothing
    states = wait_all("e2e", root, timeout=420)
    assert {s["state"] for s in states.values()} == {"done"}, states
    nodes = {}
    for d in iter_run_dirs(root / "results"):
        ev = read_eval(d)
        nodes[(read_run(d).tags["cell"], ev.eval_seed, ev.device_slot)] = ev.device["node"]
    assert len(nodes) == 16
    assert all(node == f"node-{slot}" for (_, _, slot), node in nodes.items()), nodes
    print("slot -> node:", sorted({(k[2], v) for k, v in nodes.items()}))
    # the shared cache was built once, by one job, for the two distilled cells
    manifest = read_manifest(root / "e2e" / "manifest.json")
    caches = [k for k in manifest["nodes"] if k.startswith("cache/")]
    assert len(caches) == 1 and len(manifest["nodes"][caches[0]]["cells"]) == 2
    # train jobs went out as arrays (siblings), evals with afterok on their training job
    assert any("_" in str(j["job_id"]) for k, j in manifest["jobs"].items() if k.startswith("train/"))
    # the same sweep on the local profile: the same records, apart from the device fingerprint
    local_root = tmp_path / "local"
    launch(spec, write_profile(tmp_path, max_parallel=2), local_root, REAL)
    states = wait_all("e2e", local_root, timeout=420)
    assert {s["state"] for s in states.values()} == {"done"}, states
    a, b = _comparable(root), _comparable(local_root)
    assert a.keys() == b.keys() and len(a) == 16
    for run_id in a:
        assert a[run_id] == b[run_id], run_id


def test_preempted_training_is_requeued_and_resumes_from_its_checkpoint(cluster, assets, tmp_path):
    import submitit

    # one distilled cell is enough
    spec = _spec(tmp_path, assets, "preempt", steps=300, every=5, axes={"align.weight": [0.5]})
    root = tmp_path / "slurm"
    launch(spec, "slurm", root, REAL)
    manifest = read_manifest(root / "preempt" / "manifest.json")
    (tkey,) = [k for k in manifest["jobs"] if k.startswith("train/")]
    job = manifest["jobs"][tkey]
    ckpts = Path(manifest["nodes"][tkey]["kwargs"]["run_dir"]) / "checkpoints"
    end = time.time() + 300
    while not (ckpts.is_dir() and any(p.name.startswith("step") for p in ckpts.iterdir())):
        assert time.time() < end, "training never wrote a checkpoint"
        time.sleep(0.5)
    submitit.SlurmJob(job["folder"], job["job_id"])._interrupt()  # SIGTERM + USR2, as a preemption
    states = wait_all("preempt", root, timeout=420)
    assert {s["state"] for s in states.values()} == {"done"}, states
    done_file = Path(manifest["nodes"][tkey]["done_file"])
    attempts = [json.loads(x) for x in done_file.with_suffix(".attempts.jsonl").read_text().splitlines()]
    assert len(attempts) >= 2, attempts
    assert attempts[-1]["restart_count"] >= 1 and attempts[-1]["resume_step"] > 0, attempts
    assert json.loads(done_file.read_text())["result"]["steps"] == 300


def test_a_two_task_training_job_is_one_data_parallel_run(cluster, assets, tmp_path):
    """resources.train.tasks_per_node: 2 -> one sbatch job, two processes joined by TrainJob into a gloo
    process group; it ends equal to one process with 2x accumulation, and its record names both ranks."""
    import torch
    from safetensors.torch import load_file

    from harness.config import from_dict
    from harness.config_schema import RunConfig
    from harness.train import train

    spec = write_spec(tmp_path, name="ddp", dataset=assets / "ds", steps=3, teacher=assets / "teacher",
                      axes={"align.weight": [0.0]},
                      set_extra={"train.batch_size": 4, "train.per_device_batch": 2, "train.checkpoint_every": 3,
                                 "track.wandb": "disabled"},
                      extra={"resources": {"train": {"tasks_per_node": 2, "cpus": 1}}})
    root = tmp_path / "slurm"
    launch(spec, "slurm", root, REAL)
    states = wait_all("ddp", root, timeout=600)
    assert {s["state"] for s in states.values()} == {"done"}, states
    manifest = read_manifest(root / "ddp" / "manifest.json")
    (tkey,) = [k for k in manifest["nodes"] if k.startswith("train/")]
    node = manifest["nodes"][tkey]
    done = json.loads((Path(node["kwargs"]["run_dir"]) / "done.json").read_text())
    assert sorted(r["rank"] for r in done["ranks"]) == [0, 1], done["ranks"]
    # the same config in one process: accumulation 2 instead of 2 ranks
    single = train(from_dict(RunConfig, node["kwargs"]["config"]), tmp_path / "single", progress=False)
    assert single["ranks"] == [single["ranks"][0]] and len(single["ranks"]) == 1
    a = load_file(str(Path(done["final_checkpoint"]) / "model.safetensors"))
    b = load_file(str(Path(single["final_checkpoint"]) / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)


def test_two_sweeps_sharing_a_cell_train_and_evaluate_it_once(cluster, assets, tmp_path):
    """Real cache and training: the second sweep reuses the first one's cache, training and evaluations
    (one checkpoint id), and both aggregates hold the shared cell's 4 protocol runs."""
    first = _spec(tmp_path, assets, "share-a", axes={"align.weight": [0.5]})
    second = _spec(tmp_path, assets, "share-b", axes={"align.weight": [0.5, 0.0]})
    root = tmp_path / "slurm"
    launch(first, "slurm", root, REAL)
    states = wait_all("share-a", root, timeout=420)
    assert {s["state"] for s in states.values()} == {"done"}, states
    _, first_manifest = find_manifest("share-a", root)
    (tkey,) = [k for k in states if k.startswith("train/")]
    (cell,) = first_manifest["nodes"][tkey]["cells"]
    shared = {k for k, n in first_manifest["nodes"].items() if not k.startswith("aggregate/")}
    r = launch(second, "slurm", root, REAL)
    assert not [k for k in r["submitted"] if k in shared], r["submitted"]
    states = wait_all("share-b", root, timeout=420)
    assert {s["state"] for s in states.values()} == {"done"}, states
    assert len((root / "state" / f"{tkey.replace('/', '__')}.done.attempts.jsonl").read_text().splitlines()) == 1
    evals = [read_eval(d) for d in iter_run_dirs(root / "results")]
    assert len(evals) == 8 and len({(e.checkpoint_id, e.eval_seed, e.device_slot) for e in evals}) == 8
    for sweep in ("share-a", "share-b"):
        summary = json.loads((root / sweep / "cells" / f"{cell}.json").read_text())
        assert len(summary["runs"]) == 4 and len({x["checkpoint_id"] for x in summary["runs"]}) == 1


def _shim(folder: Path, name: str, body: str) -> Path:
    folder.mkdir(exist_ok=True)
    path = folder / name
    path.write_text("#!/bin/bash\n" + body + "\n")
    path.chmod(0o755)
    return folder


def _standin_spec(tmp, assets, name):
    """One baseline cell, one slot: train -> 2 evals -> aggregate, all stand-ins (no torch in the jobs)."""
    return write_spec(tmp, name=name, dataset=assets / "ds", teacher=assets / "teacher", slots=("a100",),
                      axes={"align.weight": [0.0]})


def test_a_failing_squeue_neither_fails_nor_resubmits_live_jobs(cluster, assets, tmp_path, monkeypatch):
    from sweeps.launch import find_manifest, retry
    from sweeps.state import node_states

    monkeypatch.setenv("THAW_STANDIN_SLEEP", "20")  # exported to the jobs by sbatch
    root = tmp_path / "slurm"
    launch(_standin_spec(tmp_path, assets, "sq"), "slurm", root, STANDINS)
    _, manifest = find_manifest("sq", root)
    (tkey,) = [k for k in manifest["nodes"] if k.startswith("train/")]
    end = time.time() + 120
    while node_states(manifest, root)[tkey]["state"] != "running":
        assert time.time() < end, "the training job never started"
        time.sleep(0.5)
    real_path = os.environ["PATH"]
    monkeypatch.setenv("PATH", f"{_shim(tmp_path / 'bin', 'squeue', 'echo squeue: error: Socket timed out >&2; exit 1')}"
                               f":{real_path}")
    _, manifest = find_manifest("sq", root)
    states = node_states(manifest, root)
    assert not [k for k, s in states.items() if s["state"] in ("failed", "blocked", "not-submitted")], states
    r = retry("sq", root)
    assert r["retried"] == [] and r["submitted"] == [], r
    monkeypatch.setenv("PATH", real_path)
    states = wait_all("sq", root, timeout=300)
    assert {s["state"] for s in states.values()} == {"done"}, states
    _, manifest = find_manifest("sq", root)
    assert manifest["history"] == [] and {j["attempt"] for j in manifest["jobs"].values()} == {1}


def _launcher(spec, root, bin_dir, *env_vars, cache=False) -> subprocess.Popen:
    """`thaw sweep launch` on the slurm profile in its own session, with the shims in bin_dir first on PATH."""
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", **dict(v.split("=", 1) for v in env_vars)}
    targets = ["--target", f"train={STANDINS['train']}"] + (["--target", f"cache={STANDINS['cache']}"] if cache else [])
    return subprocess.Popen([str(Path(sys.executable).parent / "thaw"), "sweep", "launch", str(spec), "--profile",
                             "slurm", "--root", str(root), *targets, "--eval-stand-in"], env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for(marker: Path, proc: subprocess.Popen, timeout: float = 60) -> None:
    end = time.time() + timeout
    while not marker.exists():
        assert time.time() < end and proc.poll() is None, proc.communicate()[0]
        time.sleep(0.05)


def test_sigterm_during_sbatch_leaves_no_unrecorded_job(cluster, assets, tmp_path):
    import signal

    # slow real submissions; the pre-flight's `sbatch --test-only` (which queues nothing) passes straight through
    bin_dir = _shim(tmp_path / "bin", "sbatch", '[ "$1" = --test-only ] && exec /usr/bin/sbatch "$@"\n'
                    f'touch {tmp_path}/in-flight; sleep 3; exec /usr/bin/sbatch "$@"')
    spec = _standin_spec(tmp_path, assets, "sb")
    root = tmp_path / "slurm"
    proc = _launcher(spec, root, bin_dir, "THAW_STANDIN_SLEEP=60")
    _wait_for(tmp_path / "in-flight", proc)
    os.killpg(proc.pid, signal.SIGTERM)  # the launcher and the sbatch it runs, as a closed terminal does
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == -signal.SIGTERM, out  # it still ends by the signal, once the ids are recorded
    queued = subprocess.run(["squeue", "-h", "-r", "-o", "%i|%j"], capture_output=True, text=True, check=True).stdout
    ours = {line.split("|")[0] for line in queued.splitlines() if line.split("|")[1].startswith("thaw-sb-")}
    manifest = read_manifest(root / "sb" / "manifest.json")  # with the submission journal
    recorded = {str(j["job_id"]) for j in manifest["jobs"].values()}
    assert ours and ours <= recorded, (ours, recorded)
    from sweeps.launch import cancel

    cancel("sb", root)


def test_bad_resources_and_impossible_requests_are_one_line_refusals(cluster, assets, tmp_path, capsys):
    """Checked before anything is submitted: a resource typo against the schema, an impossible request
    against the cluster itself (`sbatch --test-only`), naming stage, slot and SLURM's reason."""
    from harness.cli import main as thaw

    root = tmp_path / "slurm"
    cases = {"typo": ({"train": {"gpu": 1}}, "resources.train: unknown resource 'gpu' (did you mean 'gpus'?)"),
             "memory": ({"eval": {"mem_gb": 100000}}, "pre-flight: stage eval, slot a100: SLURM refuses "),
             "gpus": ({"train": {"gres": "gpu:a100:8", "partition": "gpu_a100"}},
                      "pre-flight: stage train, slot -: SLURM refuses ")}
    for name, (resources, message) in cases.items():
        spec = write_spec(tmp_path, name=f"pf-{name}", dataset=assets / "ds", teacher=assets / "teacher",
                          slots=("a100",), axes={"align.weight": [0.0]}, extra={"resources": resources})
        rc = thaw(["sweep", "launch", str(spec), "--profile", "slurm", "--root", str(root), "--eval-stand-in"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1, err
        assert message in err, err
        if name != "typo":
            assert "Requested node configuration is not available" in err, err
        assert not (root / f"pf-{name}").exists()  # nothing written, nothing submitted
    queued = subprocess.run(["squeue", "-h", "-o", "%j"], capture_output=True, text=True, check=True).stdout
    assert "thaw-pf-" not in queued


def test_arrays_are_cut_below_max_array_size_and_the_queue_capped(cluster, assets, tmp_path):
    """A profile with max_array_size 3 and max_jobs 5: 4 sibling trainings go out as arrays of 2, at most
    5 of the sweep's jobs are queued at once, and launching again as jobs finish completes the sweep."""
    from sweeps.launch import find_manifest
    from sweeps.state import node_states

    body = yaml.safe_load((CLUSTER.parent / "profiles" / "slurm.yaml").read_text())
    profile = tmp_path / "capped.yaml"
    profile.write_text(yaml.safe_dump({**body, "name": "capped", "max_array_size": 3, "max_jobs": 5}))
    spec = write_spec(tmp_path, name="cap", dataset=assets / "ds", teacher=assets / "teacher", slots=("a100",),
                      axes={"train.seed": [0, 1, 2, 3], "align.weight": [0.0]}, extra={"protocol": {"seeds": [0],
                                                                                          "device_slots": ["a100"]}})
    root = tmp_path / "slurm"
    first = launch(spec, profile, root, STANDINS)
    assert len(first["submitted"]) == 5
    _, manifest = find_manifest("cap", root)
    arrays: dict[str, int] = {}
    for key, job in manifest["jobs"].items():
        if key.startswith("train/"):
            base = str(job["job_id"]).split("_")[0]
            arrays[base] = arrays.get(base, 0) + 1
    assert sorted(arrays.values()) == [2, 2], arrays
    end = time.time() + 300
    while True:
        _, manifest = find_manifest("cap", root)
        states = node_states(manifest, root)
        assert sum(s["state"] in ("pending", "running") for s in states.values()) <= 5
        if all(s["state"] == "done" for s in states.values()):
            break
        assert time.time() < end, states
        assert not [k for k, s in states.items() if s["state"] in ("failed", "blocked")], states
        launch(spec, profile, root, STANDINS)
        time.sleep(1)
    assert len(list(iter_run_dirs(root / "results"))) == 4


def _array_of(job_id) -> str:
    return str(job_id).partition("_")[0]


def test_each_stage_and_role_is_one_array_and_a_failed_training_cancels_only_its_cell(cluster, assets, tmp_path):
    """3 cells x 2 eval seeds: one training array, one evaluation array per (seed, slot) whose task i waits
    for training task i (aftercorr), one aggregate array: 5 sbatch calls, not one per cell. A training
    told to fail takes only its own cell's evaluations and aggregate down; the others finish; after a
    retry the whole sweep is done."""
    from sweeps.launch import find_manifest, plan, retry

    spec = write_spec(tmp_path, name="corr", dataset=assets / "ds", teacher=assets / "teacher", slots=("a100",),
                      axes={"train.seed": [0, 1, 2], "align.weight": [0.0]})
    root = tmp_path / "slurm"
    *_, graph = plan(spec, "slurm", root, STANDINS)
    bad = sorted((n for n in graph.nodes.values() if n.stage == "train"), key=lambda n: n.key)[1]
    Path(bad.kwargs["run_dir"]).mkdir(parents=True)
    (Path(bad.kwargs["run_dir"]) / "FAIL").touch()
    launch(spec, "slurm", root, STANDINS)
    _, manifest = find_manifest("corr", root)
    by_role: dict[tuple, set] = {}
    for key, job in manifest["jobs"].items():
        stage, _, rest = key.partition("/")
        role = rest.partition("/")[2]
        by_role.setdefault((stage, role), set()).add(_array_of(job["job_id"]))
    assert {k: len(v) for k, v in by_role.items()} == {("train", ""): 1, ("eval", "s0-a100"): 1,
                                                       ("eval", "s1-a100"): 1, ("aggregate", ""): 1}, by_role
    cell_of_task: dict[str, set] = {}  # task i of every array is the same cell
    for key, job in manifest["jobs"].items():
        cell_of_task.setdefault(str(job["job_id"]).partition("_")[2], set()).update(manifest["nodes"][key]["cells"])
    assert all(len(c) == 1 for c in cell_of_task.values()), cell_of_task
    states = wait_all("corr", root, timeout=300)
    bad_cell = bad.cells[0]
    of_bad = sorted(k for k, n in manifest["nodes"].items() if bad_cell in n["cells"])
    for key, s in states.items():
        if key in of_bad:
            assert s["state"] == ("failed" if key.startswith("train/") else "blocked"), (key, s)
        else:
            assert s["state"] == "done", (key, s)
    (Path(bad.kwargs["run_dir"]) / "FAIL").unlink()
    r = retry("corr", root)
    assert sorted(r["retried"]) == of_bad
    states = wait_all("corr", root, timeout=300)
    assert {s["state"] for s in states.values()} == {"done"}, states


def test_a_launcher_killed_after_sbatch_answered_leaves_held_jobs_that_status_adopts(cluster, assets, tmp_path):
    """SIGKILL (nothing can hold it off) after sbatch queued the training but before its id reached the
    journal: the job waits held, `thaw sweep status` finds it by the intent's job name, moves its pickle
    where submitit would have, records and releases it; the relaunch submits nothing twice and the sweep
    finishes with one attempt per job."""
    import signal

    from harness.cli import main as thaw
    from sweeps.launch import find_manifest

    bin_dir = _shim(tmp_path / "bin", "sbatch", '[ "$1" = --test-only ] && exec /usr/bin/sbatch "$@"\n'
                    f'out=$(/usr/bin/sbatch "$@") || exit $?; touch {tmp_path}/queued; sleep 60; echo "$out"')
    spec = _standin_spec(tmp_path, assets, "sk")
    root = tmp_path / "slurm"
    proc = _launcher(spec, root, bin_dir)
    _wait_for(tmp_path / "queued", proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    queued = subprocess.run(["squeue", "-h", "-r", "-o", "%i|%j|%r"], capture_output=True, text=True,
                            check=True).stdout
    ours = [line.split("|") for line in queued.splitlines() if line.split("|")[1].startswith("thaw-sk-")]
    assert len(ours) == 1 and ours[0][2] == "JobHeldUser", queued  # the training, held, nothing else
    _, manifest = find_manifest("sk", root)
    assert manifest["jobs"] == {} and len(manifest["intents"]) == 1, manifest  # the journal has the intent only
    assert thaw(["sweep", "status", "sk", "--root", str(root)]) == 0
    _, manifest = find_manifest("sk", root)
    (tkey,) = [k for k in manifest["nodes"] if k.startswith("train/")]
    assert manifest["jobs"][tkey]["job_id"] == ours[0][0] and manifest["jobs"][tkey]["adopted"], manifest["jobs"]
    assert manifest["intents"] == {}
    r = launch(spec, "slurm", root, STANDINS)
    assert tkey not in r["submitted"], r
    states = wait_all("sk", root, timeout=300)
    assert {s["state"] for s in states.values()} == {"done"}, states
    _, manifest = find_manifest("sk", root)
    assert manifest["history"] == [] and {j["attempt"] for j in manifest["jobs"].values()} == {1}
    strays = list((root / "sk" / "logs").glob("*.pkl"))
    assert strays == [], strays


def test_two_sweeps_launched_at_once_sharing_a_cell_submit_it_once(cluster, assets, tmp_path):
    """Two launchers started together (separate processes, slow sbatch): the root's submission lock makes
    one wait for the other, which borrows the first one's jobs for the shared cell from the ledger."""
    from sweeps.launch import find_manifest

    bin_dir = _shim(tmp_path / "bin", "sbatch", '[ "$1" = --test-only ] && exec /usr/bin/sbatch "$@"\n'
                    'sleep 1; exec /usr/bin/sbatch "$@"')
    specs = {name: write_spec(tmp_path, name=name, dataset=assets / "ds", teacher=assets / "teacher",
                              slots=("a100",), axes={"align.weight": weights})
             for name, weights in (("at-a", [0.0]), ("at-b", [0.0, 0.5]))}
    root = tmp_path / "slurm"
    procs = [_launcher(s, root, bin_dir, "THAW_STANDIN_SLEEP=5", cache=True) for s in specs.values()]
    for p in procs:
        out = p.communicate(timeout=180)[0]
        assert p.returncode == 0, out
    manifests = {name: find_manifest(name, root)[1] for name in specs}
    shared = {k for k in set(manifests["at-a"]["nodes"]) & set(manifests["at-b"]["nodes"])
              if not k.startswith("aggregate/")}  # an aggregate summarises a cell for its own sweep
    assert any(k.startswith("train/") for k in shared), shared
    for key in shared:
        ids = {m["jobs"][key]["job_id"] for m in manifests.values()}
        assert len(ids) == 1, (key, ids)  # one job, submitted by one sweep and borrowed by the other
    for name in specs:
        states = wait_all(name, root, timeout=300)
        assert {s["state"] for s in states.values()} == {"done"}, (name, states)
    for key in shared:
        attempts = root / "state" / (key.replace("/", "__") + ".done.attempts.jsonl")
        assert len(attempts.read_text().splitlines()) == 1, key
