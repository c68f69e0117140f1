"""Sweep engine: specs, cells, the graph, the local bounded pool, manifest idempotence, retry."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml
from sweep_fixtures import wait_all, write_profile, write_spec

from harness.cli import main as thaw
from harness.results import iter_run_dirs, read_eval, read_run
from sweeps.cells import plan_cells
from sweeps.graph import STANDIN_TARGETS
from sweeps.launch import find_manifest, launch, plan, retry
from sweeps.spec import load_spec
from sweeps.state import node_states, pid_alive

# (cells, distinct teacher caches, evaluation runs) each paper grid implies
PAPER_GRIDS = {
    "main": (4, 2, 16),      # Tables I/II: {LIBERO, GR1} x {w/o, with}, 2 seeds x 2 GPUs
    "students": (6, 1, 6),   # Table IV: 3 students x {w/o, with}, one A100 run; one cache for all three
    "layer": (4, 1, 4),      # Table V: 1/3, 1/2, 2/3, final at a quarter schedule, one A100 run
    "teacher": (3, 3, 12),   # Table VI: 3 teachers, 3 caches, 4-run protocol
    "lambda": (6, 1, 24),    # lambda in {0, .1, .25, .5, 1, 2}, 4-run protocol
}


@pytest.mark.parametrize("scale", ["paper", "tiny"])
@pytest.mark.parametrize("grid", sorted(PAPER_GRIDS))
def test_paper_grid_counts(grid, scale):
    spec = load_spec(f"{scale}-{grid}")
    cells = plan_cells(spec)
    n_cells, n_caches, n_evals = PAPER_GRIDS[grid]
    assert len(cells) == n_cells
    assert len({c.cache.id for c in cells if c.cache}) == n_caches
    assert sum(len(c.protocol) for c in cells) == n_evals
    assert len({c.id for c in cells}) == n_cells and len({c.name for c in cells}) == n_cells


def test_paper_grids_say_what_the_tables_need():
    layer = plan_cells(load_spec("paper-layer"))
    assert {c.get("train.steps") for c in layer} == {30000 // 4}  # a quarter of the full schedule
    assert sorted(map(str, (c.get("align.layer") for c in layer))) == ["1/2", "1/3", "2/3", "final"]
    students = plan_cells(load_spec("paper-students"))
    assert {(c.get("model.backbone.family"), c.get("align.weight")) for c in students} == {
        (f, w) for f in ("qwen3_5", "internvl", "qwen3_vl") for w in (0.0, 0.5)}
    assert all(c.protocol == ((0, "a100"),) for c in students)
    teacher = plan_cells(load_spec("paper-teacher"))
    assert {c.get("align.teacher") for c in teacher} == {"cosmos3-nano", "fast-wam", "vjepa2-ac"}
    assert all(set(c.protocol) == {(s, d) for s in (0, 1) for d in ("a100", "rtx5090")} for c in teacher)
    # the teacher table's Cosmos3-Nano cell IS the main table's distilled LIBERO cell
    main = {c.id for c in plan_cells(load_spec("paper-main"))}
    assert len(main & {c.id for c in teacher}) == 1


def test_cell_ids_are_stable_hashes_of_the_resolved_config(tmp_path):
    a = plan_cells(load_spec(write_spec(tmp_path)))
    # reordering axes and renaming the sweep changes names, never ids
    spec = yaml.safe_load((tmp_path / "t4.yaml").read_text())
    spec["axes"] = dict(reversed(list(spec["axes"].items())))
    spec["name"] = "other"
    (tmp_path / "other.yaml").write_text(yaml.safe_dump(spec))
    b = plan_cells(load_spec(tmp_path / "other.yaml"))
    assert {c.id for c in a} == {c.id for c in b}
    # a change that alters the result changes the id
    spec["set"]["train.lr"] = 2e-3  # the preset's own is 1e-3
    (tmp_path / "lr.yaml").write_text(yaml.safe_dump(spec))
    assert not {c.id for c in a} & {c.id for c in plan_cells(load_spec(tmp_path / "lr.yaml"))}
    assert all(c.config["track"]["group"] == c.id for c in a)


def test_zip_include_exclude(tmp_path):
    p = tmp_path / "z.yaml"
    p.write_text(yaml.safe_dump({
        "name": "z", "base": "tiny", "set": {"align.weight": 0.0},
        "axes": {"pair": {"train.lr": [1e-4, 3e-4], "train.seed": [1, 2], "labels": ["slow", "fast"]},
                 "train.steps": [10, 20]},
        "exclude": [{"train.seed": 2, "train.steps": 20}], "include": [{"train.steps": 99}]}))
    cells = plan_cells(load_spec(p))
    got = {(c.get("train.lr"), c.get("train.seed"), c.get("train.steps")) for c in cells}
    assert got == {(1e-4, 1, 10), (1e-4, 1, 20), (3e-4, 2, 10), (1e-3, 0, 99)}  # include: the preset's lr
    assert "pair=slow,steps=10" in {c.name for c in cells}


def _one_line_error(capsys, argv):
    rc = thaw(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    return err


def test_bad_input_is_refused_before_submission(tmp_path, capsys):
    root = tmp_path / "root"
    spec = yaml.safe_load(write_spec(tmp_path).read_text())
    cases = {
        "key": ({**spec, "axes": {"train.stepz": [1, 2]}}, "unknown config key 'train.stepz' (did you mean 'train.steps'?)"),
        "empty": ({**spec, "axes": {"align.weight": []}}, "axis 'align.weight' is empty"),
        "slot": ({**spec, "protocol": {"seeds": [0], "device_slots": ["h100"]}},
                 "device slot 'h100' is not in cluster profile 'local'"),
        "value": ({**spec, "axes": {"train.steps": ["many"]}}, "train.steps must be an integer"),
        "teacher": ({**spec, "teachers": {}}, "needs teacher 'cosmos3-nano'"),
    }
    for name, (body, message) in cases.items():
        path = tmp_path / f"bad-{name}.yaml"
        path.write_text(yaml.safe_dump(body))
        err = _one_line_error(capsys, ["sweep", "launch", str(path), "--root", str(root), "--eval-stand-in"])
        assert message in err, (name, err)
        assert not root.exists(), f"{name}: something was written before the input was checked"
    err = _one_line_error(capsys, ["sweep", "launch", str(tmp_path / "t4.yaml"), "--root", str(root),
                                   "--target", "eval=no_such_module:EvalJob"])
    assert "stage target 'no_such_module:EvalJob' cannot be imported" in err
    assert not root.exists()


STANDINS = dict(STANDIN_TARGETS)


def _overlap(state_dir: Path) -> int:
    """Most jobs alive at one moment, from each job's start (attempts) and end (done marker mtime)."""
    spans = []
    for done in state_dir.glob("*.done.json"):
        start = json.loads(done.with_suffix(".attempts.jsonl").read_text().splitlines()[0])["started"]
        spans.append((start, done.stat().st_mtime))
    return max(sum(1 for a, b in spans if a <= t < b) for t, _ in spans)


def test_local_sweep_bounded_pool_idempotent_launch_and_records(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0.6")
    root = tmp_path / "root"
    spec, profile = write_spec(tmp_path), write_profile(tmp_path, max_parallel=2)
    r = launch(spec, profile, root, STANDINS)
    assert r["runner_pid"] and len(r["submitted"]) == 1 + 4 + 16 + 4
    again = launch(spec, profile, root, STANDINS)  # while it runs: nothing new, no second runner
    assert again["submitted"] == [] and again["runner_pid"] is None
    states = wait_all("t4", root, timeout=120)
    assert {s["state"] for s in states.values()} == {"done"}
    assert _overlap(root.resolve() / "state") <= 2
    third = launch(spec, profile, root, STANDINS)
    assert third["submitted"] == [] and third["runner_pid"] is None and third["before"] == {"done": 25}
    # records through the results store: 4 cells x 4 protocol runs, aggregated per cell
    runs = list(iter_run_dirs(root / "results"))
    assert len(runs) == 16
    assert {(read_eval(d).eval_seed, read_eval(d).device_slot) for d in runs} == {
        (s, d) for s in (0, 1) for d in ("a100", "rtx5090")}
    assert all(read_run(d).tags["sweep"] == "t4" for d in runs)
    cells = list((root / "t4" / "cells").glob("*.json"))
    assert len(cells) == 4 and all(len(json.loads(c.read_text())["runs"]) == 4 for c in cells)
    assert thaw(["sweep", "status", "t4", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert "done 4/4" in out and "25 done" in out


def test_failure_shows_log_blocks_children_and_retry_runs_only_them(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    root = tmp_path / "root"
    spec, profile = write_spec(tmp_path, name="tf"), write_profile(tmp_path, max_parallel=2)
    _, cells, _, graph = plan(spec, profile, root, STANDINS)
    victim, trained, evaluated = cells[1].id, cells[1].train, cells[1].evaluation
    fail = Path(graph.nodes[f"train/{trained}"].kwargs["run_dir"]) / "FAIL"
    fail.parent.mkdir(parents=True)
    fail.write_text("")
    launch(spec, profile, root, STANDINS)
    states = wait_all("tf", root, timeout=120)
    assert states[f"train/{trained}"]["state"] == "failed"
    log = states[f"train/{trained}"]["log"]
    assert log and "told to fail" in Path(log).read_text()
    assert all(states[k]["state"] == "blocked" for k in states
               if k.startswith(("eval/" + evaluated, "aggregate/" + victim)))
    assert sum(s["state"] == "done" for s in states.values()) == 25 - 6
    assert thaw(["sweep", "status", "tf", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert f"FAILED train/{trained}" in out and log in out
    done_before = {p: p.stat().st_mtime for p in [*(root / "state").glob("*.done.json"),
                                                  *(root / "tf" / "state").glob("*.done.json")]}
    fail.unlink()
    r = retry("tf", root)
    assert sorted(r["retried"]) == sorted([f"train/{trained}", f"aggregate/{victim}"]
                                          + [k for k in states if k.startswith("eval/" + evaluated)])
    states = wait_all("tf", root, timeout=120)
    assert {s["state"] for s in states.values()} == {"done"}
    assert all(p.stat().st_mtime == m for p, m in done_before.items())  # finished work was not redone


def test_killing_the_launching_shell_loses_nothing(tmp_path):
    root = tmp_path / "root"
    spec, profile = write_spec(tmp_path, name="tk"), write_profile(tmp_path)
    env = {**os.environ, "THAW_STANDIN_SLEEP": "0.3"}
    shell = subprocess.Popen(["bash", "-c", f"{Path(sys.executable).parent / 'thaw'} sweep launch {spec} --profile {profile} "
                              f"--root {root} --target train={STANDINS['train']} --target cache={STANDINS['cache']} "
                              f"--eval-stand-in; sleep 30"], env=env, start_new_session=True,
                             stdout=subprocess.PIPE, text=True)
    line = shell.stdout.readline()
    assert "submitted 25" in line, line
    time.sleep(0.5)
    os.killpg(shell.pid, signal.SIGKILL)  # the shell and everything in its session
    shell.wait(10)
    states = wait_all("tk", root, timeout=120)
    assert {s["state"] for s in states.values()} == {"done"}


def test_a_multi_gpu_training_stage_runs_one_task_per_gpu(tmp_path):
    """The paper's `resources.train.gpus: 4` becomes 4 tasks of one job (then TrainJob joins them into one
    process group), not one process holding four GPUs; other stages keep one task."""
    from sweeps.profiles import load_profile
    from sweeps.slurm import executor_params

    profile = load_profile("slurm")
    train = profile.resources("train", None, {"train": {"gpus": 4, "nodes": 2}})
    params = executor_params(train, "t", [])
    assert (params["tasks_per_node"], params["gpus_per_node"], params["nodes"]) == (4, 4, 2)
    # a cache job builds one shard per GPU too; evaluation and aggregation keep one task
    assert executor_params(profile.resources("cache", None, {"cache": {"gpus": 4}}), "c", [])["tasks_per_node"] == 4
    assert "tasks_per_node" not in executor_params(profile.resources("eval", "a100", {"eval": {"gpus": 2}}), "e", [])
    explicit = profile.resources("train", None, {"train": {"gpus": 4, "tasks_per_node": 1}})
    assert executor_params(explicit, "t", [])["tasks_per_node"] == 1
    cells = plan_cells(load_spec("paper-main"))
    from sweeps.graph import build_graph

    graph = build_graph(load_spec("paper-main"), cells, profile, tmp_path)
    trains = [n for n in graph.nodes.values() if n.stage == "train"]
    assert trains and all(n.resources["tasks_per_node"] == 4 for n in trains)  # the paper's 4xA100


def _wait_running(sweep: str, root: Path, stage: str, n: int, timeout: float = 60) -> dict:
    end = time.time() + timeout
    while True:
        states = wait_all(sweep, root, timeout=timeout, until=("done", "running", "pending", "not-submitted",
                                                                "failed", "blocked", "cancelled"))
        running = {k: s for k, s in states.items() if k.startswith(stage + "/") and s["state"] == "running"}
        if len(running) >= n:
            return running
        assert time.time() < end, f"never {n} {stage} jobs running: {states}"
        time.sleep(0.2)


def _small_spec(tmp_path: Path, name: str) -> Path:
    """2 distilled cells (one shared cache), one slot x 2 seeds: 1 + 2 + 4 + 2 = 9 jobs."""
    return write_spec(tmp_path, name=name, slots=("a100",), axes={"train.seed": [0, 1], "align.weight": [0.5]})


def test_relaunch_alone_resumes_after_the_runner_process_group_is_killed(tmp_path, monkeypatch):
    """A reboot or the OOM killer takes the runner and its jobs at once: status shows nothing failed, and
    `launch` again (no retry) runs the interrupted work to the end, each stage once."""
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "30")
    root = tmp_path / "root"
    spec, profile = _small_spec(tmp_path, "tg"), write_profile(tmp_path, max_parallel=2)
    runner = launch(spec, profile, root, STANDINS)["runner_pid"]
    running = _wait_running("tg", root, "train", 2)
    os.killpg(runner, signal.SIGKILL)  # the runner started its own session: this is everything it ran
    end = time.time() + 20
    # the runner too: a SIGKILL is delivered asynchronously, and a runner not yet gone still owns its jobs
    while pid_alive(runner) or any(psutil.pid_exists(int(s["job_id"])) and
                                   psutil.Process(int(s["job_id"])).status() != "zombie" for s in running.values()):
        assert time.time() < end, "the killed process group's runner or jobs are still alive"
        time.sleep(0.1)
    _, manifest = find_manifest("tg", root)
    states = node_states(manifest, root)
    assert {states[k]["state"] for k in running} == {"not-submitted"}, states
    assert not [k for k, s in states.items() if s["state"] in ("failed", "blocked")], states
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    r = launch(spec, profile, root, STANDINS)
    assert r["runner_pid"] and set(running) <= set(r["submitted"])
    states = wait_all("tg", root, timeout=120)
    assert {s["state"] for s in states.values()} == {"done"}, states
    assert len(list(iter_run_dirs(root / "results"))) == 4  # 2 cells x 2 seeds, none twice


def test_cancel_stops_running_local_jobs_and_says_which(tmp_path, monkeypatch, capsys):
    """submitit's local jobs ignore SIGTERM: cancel must really end them (and their children) and name them;
    a launch afterwards runs the cancelled work again."""
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "60")
    root = tmp_path / "root"
    spec, profile = _small_spec(tmp_path, "tc"), write_profile(tmp_path, max_parallel=2)
    launch(spec, profile, root, STANDINS)
    running = _wait_running("tc", root, "train", 2)
    controllers = [psutil.Process(int(s["job_id"])) for s in running.values()]
    end = time.time() + 20
    while not all(p.children() for p in controllers):  # each controller has started its task
        assert time.time() < end, "a local job never started its task"
        time.sleep(0.1)
    trees = controllers + [c for p in controllers for c in p.children(recursive=True)]
    t0 = time.time()
    assert thaw(["sweep", "cancel", "tc", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert time.time() - t0 < 15
    for key, s in running.items():
        assert f"{key} (pid {s['job_id']})" in out, out
    assert not [p.pid for p in trees if p.is_running() and p.status() != "zombie"], "cancel left job processes alive"
    _, manifest = find_manifest("tc", root)
    states = node_states(manifest, root)
    assert {states[k]["state"] for k in running} == {"cancelled"}
    time.sleep(1)
    assert not any(Path(manifest["nodes"][k]["done_file"]).is_file() for k in running)
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    r = launch(spec, profile, root, STANDINS)
    assert set(running) <= set(r["submitted"])
    states = wait_all("tc", root, timeout=120)
    assert {s["state"] for s in states.values()} == {"done"}, states


def test_two_sweeps_sharing_a_cell_run_it_once(tmp_path, monkeypatch):
    """Cells and caches are named by what decides them: a second sweep under the same root that plans a
    cell (and cache) the first one finished submits neither again, and its aggregate counts each
    (checkpoint, eval seed, slot) of the shared store once."""
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    root = tmp_path / "root"
    profile = write_profile(tmp_path)
    first = write_spec(tmp_path, name="first", slots=("a100",), axes={"train.seed": [0, 1], "align.weight": [0.5]})
    second = write_spec(tmp_path, name="second", slots=("a100",), axes={"train.seed": [0], "align.weight": [0.5, 0.0]})
    launch(first, profile, root, STANDINS)
    wait_all("first", root, timeout=120)
    _, a, _, _ = plan(first, profile, root, STANDINS)
    _, b, _, _ = plan(second, profile, root, STANDINS)
    shared = {c.id for c in a} & {c.id for c in b}
    assert len(shared) == 1 and a[0].cache.id == b[0].cache.id
    (cell,) = shared
    (shared_cell,) = [c for c in a if c.id == cell]
    r = launch(second, profile, root, STANDINS)
    assert not [k for k in r["submitted"] if shared_cell.train in k or shared_cell.evaluation in k], r["submitted"]
    assert not [k for k in r["submitted"] if k.startswith("cache/")]  # the shared cache is not rebuilt
    states = wait_all("second", root, timeout=120)
    assert {s["state"] for s in states.values()} == {"done"}, states
    attempts = (root / "state" / f"train__{shared_cell.train}.done.attempts.jsonl").read_text().splitlines()
    assert len(attempts) == 1  # trained once, by the first sweep
    runs = [read_eval(d) for d in iter_run_dirs(root / "results")]
    keys = [(e.checkpoint_id, e.eval_seed, e.device_slot) for e in runs]
    assert len(runs) == 6 and len(set(keys)) == 6  # 2 + 1 cells x 2 seeds, nothing twice
    for sweep in ("first", "second"):
        summary = json.loads((root / sweep / "cells" / f"{cell}.json").read_text())
        assert [(x["eval_seed"], x["device_slot"]) for x in summary["runs"]] == [(0, "a100"), (1, "a100")]


def test_two_local_sweeps_running_at_once_run_a_shared_cell_once(tmp_path, monkeypatch):
    """Two sweeps launched together on the local profile, each with its own runner: the shared cell's
    jobs run one after the other (a stage job waits for the one already running it and finds it done),
    so the cell is trained once, each evaluation is one record, and both aggregates hold its runs."""
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "3")
    root = tmp_path / "root"
    profile = write_profile(tmp_path)
    specs = [write_spec(tmp_path, name=name, slots=("a100",), axes={"train.seed": [0], "align.weight": weights})
             for name, weights in (("now-a", [0.5]), ("now-b", [0.5, 0.0]))]
    for spec in specs:
        launch(spec, profile, root, STANDINS)
    for name in ("now-a", "now-b"):
        states = wait_all(name, root, timeout=180)
        assert {s["state"] for s in states.values()} == {"done"}, (name, states)
    (c,) = plan(specs[0], profile, root, STANDINS)[1]
    cell = c.id
    for key in (f"train__{c.train}", f"eval__{c.evaluation}__s0-a100", f"eval__{c.evaluation}__s1-a100"):
        assert len((root / "state" / f"{key}.done.attempts.jsonl").read_text().splitlines()) == 1, key
    runs = [read_eval(d) for d in iter_run_dirs(root / "results")]
    assert len(runs) == 4 and len({(e.checkpoint_id, e.eval_seed, e.device_slot) for e in runs}) == 4
    for sweep in ("now-a", "now-b"):
        assert len(json.loads((root / sweep / "cells" / f"{cell}.json").read_text())["runs"]) == 2


def test_a_checkpoint_id_does_not_depend_on_where_the_cache_was(tmp_path):
    from harness.eval.policies import checkpoint_id

    def policy(name: str, align: dict) -> Path:
        folder = tmp_path / name
        folder.mkdir()
        (folder / "model.safetensors").write_bytes(b"same weights")
        (folder / "policy.json").write_text(json.dumps({"format": 1, "model": {"views": ["a"]}, "align": align},
                                                       indent=2))
        return folder

    a = policy("a", {"weight": 0.5, "cache": "/sweeps/one/caches/k1"})
    b = policy("b", {"cache": "/elsewhere/caches/k1", "weight": 0.5})
    c = policy("c", {"weight": 1.0, "cache": "/sweeps/one/caches/k1"})
    assert checkpoint_id(a) == checkpoint_id(b) != checkpoint_id(c)


def test_a_sweep_name_cannot_leave_the_root(tmp_path, capsys):
    root = tmp_path / "root"
    for bad in ("../../escape", "results", ".hidden", "a/b"):
        spec = write_spec(tmp_path, name="x")
        body = yaml.safe_load(spec.read_text())
        body["name"] = bad
        spec.write_text(yaml.safe_dump(body))
        err = _one_line_error(capsys, ["sweep", "launch", str(spec), "--root", str(root), "--eval-stand-in"])
        assert f"name {bad!r} must be one folder name under --root" in err, err
    assert not root.exists() and not (tmp_path.parent / "escape").exists()


def test_resources_are_checked_against_one_schema(tmp_path, capsys):
    """Spec and profile resources: unknown keys get did-you-mean, values must be non-negative numbers."""
    root = tmp_path / "root"
    spec = yaml.safe_load(write_spec(tmp_path).read_text())
    cases = {
        "gpu": ({"train": {"gpu": 4}}, "resources.train: unknown resource 'gpu' (did you mean 'gpus'?)"),
        "memory": ({"train": {"memory_gb": 64}}, "unknown resource 'memory_gb' (did you mean 'mem_gb'?)"),
        "negative": ({"eval": {"gpus": -1}}, "resources.eval.gpus must be an integer >= 0, got -1"),
        "text": ({"train": {"time_min": "abc"}}, "resources.train.time_min must be an integer >= 1, got 'abc'"),
    }
    for name, (resources, message) in cases.items():
        path = tmp_path / f"res-{name}.yaml"
        path.write_text(yaml.safe_dump({**spec, "resources": resources}))
        err = _one_line_error(capsys, ["sweep", "plan", str(path), "--root", str(root)])
        assert message in err, (name, err)
    profile = tmp_path / "p.yaml"
    for body, message in (({"backend": "slurm", "stages": {"train": {"ntasks_per_node": 2}}},
                           "unknown resource 'ntasks_per_node' (did you mean 'tasks_per_node'?)"),
                          ({"backend": "slurm", "max_job": 3}, "unknown profile key 'max_job' (did you mean 'max_jobs'?)"),
                          ({"backend": "slurm", "requeue": -1}, "requeue must be an integer >= 0, got -1"),
                          ({"backend": "slurm", "setup": "module load cuda"}, "setup must be a list of shell lines")):
        profile.write_text(yaml.safe_dump(body))
        err = _one_line_error(capsys, ["sweep", "plan", str(tmp_path / "t4.yaml"), "--profile", str(profile),
                                       "--root", str(root)])
        assert message in err, err
    assert not root.exists()


def test_paper_eval_jobs_are_sized_from_episodes_and_step_limits(tmp_path):
    """Without plan figures a paper evaluation job gets the worst-case budget of its own benchmark (the
    spec sizes its cores and memory, not its time): every episode at its step limit."""
    from sweeps.graph import build_graph
    from sweeps.profiles import load_profile
    from sweeps.resources import eval_budget

    for name in ("paper-main", "paper-students", "paper-layer", "paper-teacher", "paper-lambda"):
        spec = load_spec(name)
        assert "time_min" not in spec.resources["eval"], name
        graph = build_graph(spec, plan_cells(spec), load_profile("slurm"), tmp_path / name)
        for n in (n for n in graph.nodes.values() if n.stage == "eval"):
            need = eval_budget(n.kwargs["config"]["data"]["benchmark"], n.resources["cpus"])
            assert n.resources["time_min"] == need["time_min"] and n.resources["mem_gb"] >= need["mem_gb"], name
            assert n.kwargs["sizing"]["source"] == "worst-case budget" and n.kwargs["sizing"]["eval"] == {}
    assert eval_budget("libero", 16) == {"time_min": 172, "mem_gb": 24}  # 660,000 steps at 80 steps/s, x1.25
    assert eval_budget("robocasa-gr1", 16)["time_min"] == 90


def test_the_example_site_profile_plans_the_paper_sweeps(tmp_path, capsys):
    """With a profile's eval_plan figures every paper evaluation job gets the workers, episodes in flight
    and --max-batch of its node's plan and the plan's minutes x the margin as its time limit; the stage
    ids stay those of the unsized plan (those settings are result-neutral), and `thaw sweep plan`
    prints each cell's predicted evaluation hours."""
    from harness.eval import capacity
    from sweeps.eval_sizing import job_protocol
    from sweeps.graph import build_graph
    from sweeps.profiles import load_profile

    profile = load_profile("site-example")
    assert profile.setup and profile.max_jobs == 4000 and profile.requeue == 3 and profile.eval_plan.margin == 1.5
    spec = load_spec("paper-main")
    cells = plan_cells(spec)
    graph = build_graph(spec, cells, profile, tmp_path / "site")
    plain = build_graph(spec, cells, load_profile("slurm"), tmp_path / "plain")
    assert set(graph.nodes) == set(plain.nodes)
    evals = [n for n in graph.nodes.values() if n.stage == "eval"]
    assert {n.resources["partition"] for n in evals} == {"a100", "rtx5090"}
    for n in evals:
        config = n.kwargs["config"]
        node = capacity.Node(16, profile.eval_plan.supply[n.slot], accelerator=True, reserved=1)
        p = capacity.predict(job_protocol(config), node, profile.eval_plan.env_rates[config["data"]["benchmark"]])
        assert n.kwargs["sizing"]["eval"] == {"workers": p.shards, "env_slots": p.slots, "max_batch": p.max_batch}
        assert n.resources["time_min"] == math.ceil(p.minutes_per_run * 1.5) and p.shards == 15
        assert n.kwargs["sizing"]["predicted_min"] == round(p.minutes_per_run, 1)
    from sweeps.stages import EvalStage

    stage = EvalStage(**evals[0].kwargs)
    assert stage.config["eval"]["workers"] == 15 and evals[0].kwargs["config"]["eval"]["workers"] == 0
    assert thaw(["sweep", "plan", "paper-main", "--profile", "site-example", "--root", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "libero on a100:" in out and "eval.workers=15" in out and "eval h" in out
    libero = [c for c in cells if c.get("data.benchmark") == "libero"][0]
    hours = sum(n.kwargs["sizing"]["predicted_min"] for n in evals if libero.id in n.cells) / 60
    assert re.search(rf"{libero.id}\s.*\s{hours:.1f}\s*$", out, re.M), out


def test_a_bad_eval_plan_is_one_line(tmp_path, capsys):
    for body, message in (("eval_plan: {supply: {a100: '8'}}", "eval_plan.supply.a100: policy supply '8'"),
                          ("eval_plan: {env_rates: {libero: 'physics=1'}}", "eval_plan.env_rates.libero: --env-rates"),
                          ("eval_plan: {margin: 0.5}", "eval_plan.margin must be a number >= 1"),
                          ("eval_plan: {speed: 3}", "eval_plan.speed: unknown key")):
        profile = tmp_path / "p.yaml"
        profile.write_text("name: p\nbackend: local\n" + body + "\n")
        err = _one_line_error(capsys, ["sweep", "plan", "paper-main", "--profile", str(profile), "--root",
                                       str(tmp_path / "root")])
        assert message in err, err


def test_a_damaged_done_marker_is_one_line(tmp_path):
    """A sweep reads its stages' done markers (which checkpoint a training finished with, which run an
    evaluation wrote): a damaged one names the file instead of a JSON traceback."""
    from harness.errors import ThawError
    from sweeps.stages import final_checkpoint

    (tmp_path / "done.json").write_text('{"final_checkpoint": ')
    with pytest.raises(ThawError, match=r"training done marker '.*done\.json' is not valid JSON") as err:
        final_checkpoint(tmp_path)
    assert "\n" not in str(err.value)
