"""The sweep engine on the real single-host SLURM (sweeps/cluster/start_slurm.sh; .ci/run starts it).

A 4-cell tiny sweep runs cache -> train (real harness jobs) -> 2 seeds x 2 slots evaluation ->
aggregate; slot a100 must have run on node-a100 and rtx5090 on node-rtx5090 (read from the
records); the same sweep on the local profile gives the same records minus the device; a
training job sent a preemption signal is requeued and resumes from its checkpoint.
Evaluation is the stand-in (sweeps.standins.StandInEval): real rollouts need the simulator.
"""

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from sweep_fixtures import wait_all, write_profile, write_spec

from harness.results import iter_run_dirs, read_episodes, read_eval, read_run
from sweeps.graph import STANDIN_TARGETS
from sweeps.launch import launch

pytestmark = pytest.mark.slurm
CLUSTER = Path(__file__).resolve().parents[1] / "sweeps" / "cluster"
REAL = {"eval": STANDIN_TARGETS["eval"]}  # real cache and training, stand-in evaluation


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
    manifest = json.loads((root / "e2e" / "manifest.json").read_text())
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
    manifest = json.loads((root / "preempt" / "manifest.json").read_text())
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
    manifest = json.loads((root / "ddp" / "manifest.json").read_text())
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
