"""Stage identity: each job's id is the hash of what decides its output. A training does not depend on
how its checkpoint is later evaluated (eval.*), nor on tags or names; an evaluation is its training,
seed, slot and eval settings. Cells that differ only in their protocol share their training and the
evaluations their protocols have in common, and the tables of both studies read the shared records."""

import json
from pathlib import Path

import pytest
from dry_fixtures import paper_datasets
from sweep_fixtures import wait_all, write_profile, write_spec

import sweeps.cells
from analysis.filters import mask
from analysis.load import load_results
from harness.cli import main as thaw
from harness.results import iter_run_dirs, memberships, read_run
from sweeps.cells import plan_cells
from sweeps.dry import dry_spec
from sweeps.graph import STANDIN_TARGETS
from sweeps.launch import launch, plan
from sweeps.spec import load_spec

STANDINS = STANDIN_TARGETS


def _pair(tmp_path: Path):
    """Two sweeps of one cell: 'main' evaluates it 2 seeds x 2 slots, 'students' once (seed 0, a100)."""
    axes = {"train.seed": [0], "align.weight": [0.5]}
    main = write_spec(tmp_path, name="main", axes=axes, extra={"study": "main"})
    students = write_spec(tmp_path, name="students", axes=axes, slots=("a100",),
                          extra={"study": "students", "protocol": {"seeds": [0], "device_slots": ["a100"]}})
    return main, students


def test_the_training_id_leaves_out_the_protocol_tags_and_names(tmp_path):
    main, students = _pair(tmp_path)
    (a,), (b,) = plan_cells(load_spec(main)), plan_cells(load_spec(students))
    assert a.id != b.id  # the cells aggregate different protocols ...
    assert a.train == b.train and a.evaluation == b.evaluation  # ... of one training, evaluated alike
    assert a.config["track"]["tags"] != b.config["track"]["tags"]
    # what a training reads does change its id: the seed, the weight, the teacher cache
    seeded = write_spec(tmp_path, name="seeded", axes={"train.seed": [1], "align.weight": [0.5]})
    other_teacher = write_spec(tmp_path, name="other", axes={"train.seed": [0], "align.weight": [0.5]},
                               teacher=tmp_path / "another-teacher")
    (c,), (d,) = plan_cells(load_spec(seeded)), plan_cells(load_spec(other_teacher))
    assert len({a.train, c.train, d.train}) == 3
    # an eval setting changes the evaluation, not the training
    episodes = write_spec(tmp_path, name="episodes", axes={"train.seed": [0], "align.weight": [0.5]},
                          set_extra={"eval.episodes_per_task": 3})
    (e,) = plan_cells(load_spec(episodes))
    assert e.train == a.train and e.evaluation != a.evaluation


def _ids(spec: Path) -> dict[str, tuple[str, str | None]]:
    """cell name -> (train id, cache id)"""
    return {c.name: (c.train, c.cache.id if c.cache else None) for c in plan_cells(load_spec(spec))}


def test_a_teacher_or_dataset_changed_in_place_is_a_new_cache_and_training(tmp_path):
    from harness import integrity

    spec = write_spec(tmp_path, axes={"align.weight": [0.0, 0.5]})
    absent = _ids(spec)  # neither folder exists yet: known by their paths, as on a planning machine
    teacher, data = tmp_path / "teacher", tmp_path / "ds"
    (data / "meta").mkdir(parents=True)
    teacher.mkdir()
    (teacher / "model.safetensors").write_bytes(b"weights v1")
    integrity.record(teacher, [teacher / "model.safetensors"])
    (data / "data.parquet").write_bytes(b"episodes v1")
    integrity.record(data, [data / "data.parquet"])
    (data / "meta" / "stats.json").write_text('{"action": {"mean": [0.0]}}')
    first = _ids(spec)
    assert first["weight=0"][0] != absent["weight=0"][0]  # what the dataset holds is in every training id
    assert first == _ids(spec)  # planned again, unchanged: the same ids
    # the teacher retrained in place (same path, other bytes): a new cache and a new distilled training,
    # the baseline untouched
    (teacher / "model.safetensors").write_bytes(b"weights v2")
    integrity.record(teacher, [teacher / "model.safetensors"])
    retrained = _ids(spec)
    assert retrained["weight=0"] == first["weight=0"]
    assert retrained["weight=0.5"][1] != first["weight=0.5"][1] and retrained["weight=0.5"][0] != first["weight=0.5"][0]
    # the same bytes written again (a deterministic retraining): the ids stand
    (teacher / "model.safetensors").write_bytes(b"weights v2")
    integrity.record(teacher, [teacher / "model.safetensors"])
    assert _ids(spec) == retrained
    # other normalisation statistics in the dataset's (unlisted) meta: every training and cache is new
    (data / "meta" / "stats.json").write_text('{"action": {"mean": [0.5]}}')
    restated = _ids(spec)
    assert all(restated[n][0] != retrained[n][0] for n in restated)
    assert restated["weight=0.5"][1] != retrained["weight=0.5"][1]


def test_a_foreign_dataset_keeps_its_id_while_first_use_records_its_digests(tmp_path):
    from harness import integrity

    data = tmp_path / "ds"
    (data / "data").mkdir(parents=True)
    big = data / "data" / "file-000.parquet"
    big.write_bytes(b"x" * (integrity.SMALL + 1))
    (data / "info.json").write_text("{}")
    before = integrity.content_id(data)
    integrity.record(data, [big], source="first-use")  # what a first read records in a foreign dataset
    assert integrity.content_id(data) == before
    big.write_bytes(b"y" * (integrity.SMALL + 2))  # rewritten by another tool: size and time change
    assert integrity.content_id(data) != before
    assert integrity.content_id(tmp_path / "absent") is None and integrity.content_id("org/hub-name") is None


def test_cells_differing_in_protocol_train_and_evaluate_once_and_both_tables_read_them(tmp_path, monkeypatch):
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    root, profile = tmp_path / "root", write_profile(tmp_path)
    main, students = _pair(tmp_path)
    launch(main, profile, root, STANDINS)
    assert {s["state"] for s in wait_all("main", root, timeout=120).values()} == {"done"}
    r = launch(students, profile, root, STANDINS)
    (cell,) = plan(students, profile, root, STANDINS)[1]
    assert r["submitted"] == [f"aggregate/{cell.id}"], r["submitted"]  # nothing trained or evaluated again
    assert {s["state"] for s in wait_all("students", root, timeout=120).values()} == {"done"}
    assert len((root / "state" / f"train__{cell.train}.done.attempts.jsonl").read_text().splitlines()) == 1
    summary = json.loads((root / "students" / "cells" / f"{cell.id}.json").read_text())
    assert [(x["eval_seed"], x["device_slot"]) for x in summary["runs"]] == [(0, "a100")]
    # the shared record is filed under the students' cell too, and only that one
    runs = list(iter_run_dirs(root / "results"))
    assert len(runs) == 4
    filed = {d.name: memberships(d) for d in runs}
    shared = [d for d, m in filed.items() if m]
    assert len(shared) == 1 and filed[shared[0]][0]["study"] == "students"
    assert read_run(root / "results" / shared[0]).tags["study"] == "main"
    res = load_results(root / "results", collapse=False)
    assert mask(res.evals, ["tag.study=main"]).sum() == 4
    assert mask(res.evals, ["tag.study=students"]).sum() == 1
    assert mask(res.evals, ["tag.study in students,layer"]).sum() == 1
    assert mask(res.evals, ["tag.study!=students"]).sum() == 3
    # launching the students sweep again adds nothing: the membership is one file however often it is filed
    launch(students, profile, root, STANDINS)
    assert len(memberships(root / "results" / shared[0])) == 1


def _cell_named_root(tmp_path, monkeypatch):
    """A root written before stage ids: every stage named by its cell, all done."""
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    root, profile = tmp_path / "root", write_profile(tmp_path)
    spec = write_spec(tmp_path, name="old", axes={"train.seed": [0, 1], "align.weight": [0.5]})
    with monkeypatch.context() as m:
        m.setattr(sweeps.cells, "train_id", lambda config, cache, digests=None: sweeps.cells.cell_id(config))
        m.setattr(sweeps.cells, "eval_id", lambda train, config, eval_digest=None: train)
        launch(spec, profile, root, STANDINS)
        assert {s["state"] for s in wait_all("old", root, timeout=120).values()} == {"done"}
        old_cells = plan_cells(load_spec(spec))
    assert {c.train for c in old_cells} == {c.id for c in old_cells}
    return root, profile, spec, old_cells


@pytest.mark.parametrize("linked", [False, True])
def test_a_launch_killed_while_moving_a_cell_named_root_trains_nothing_again(tmp_path, monkeypatch, linked):
    """Killed just before or just after a training's link under its train id is made (its done marker
    copied or not): the next launch moves what is left and submits nothing."""
    root, profile, spec, _ = _cell_named_root(tmp_path, monkeypatch)
    attempts = {p.name: p.read_text() for p in (root / "state").glob("*.attempts.jsonl")}
    link = Path.symlink_to

    def killed(self, *args, **kwargs):
        if linked:
            link(self, *args, **kwargs)
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(Path, "symlink_to", killed)
        with pytest.raises(KeyboardInterrupt):
            launch(spec, profile, root, STANDINS)
    assert len([p for p in (root / "runs").iterdir() if p.is_symlink()]) == int(linked)
    r = launch(spec, profile, root, STANDINS)
    assert r["submitted"] == [], r["submitted"]
    assert {s["state"] for s in wait_all("old", root, timeout=60).values()} == {"done"}
    assert {p.name: p.read_text() for p in (root / "state").glob("*.attempts.jsonl")} == attempts
    assert len([p for p in (root / "runs").iterdir() if p.is_symlink()]) == 2


def test_a_root_in_the_cell_named_layout_is_not_trained_again(tmp_path, monkeypatch):
    """Roots written before stage ids held trainings under runs/<cell id>/train with done markers named
    by the cell: a launch on such a root reuses them (and their evaluations' markers) instead of retraining."""
    root, profile, spec, old_cells = _cell_named_root(tmp_path, monkeypatch)
    assert sorted(p.name for p in (root / "runs").iterdir()) == sorted(c.id for c in old_cells)
    attempts = {p.name: p.read_text() for p in (root / "state").glob("*.attempts.jsonl")}
    r = launch(spec, profile, root, STANDINS)
    assert r["submitted"] == [], r["submitted"]
    states = wait_all("old", root, timeout=60)
    assert {s["state"] for s in states.values()} == {"done"}, states
    # nothing ran again: no job started; each training is now also found under its train id
    assert {p.name: p.read_text() for p in (root / "state").glob("*.attempts.jsonl")} == attempts
    for c in plan_cells(load_spec(spec)):
        assert (root / "runs" / c.train / "train" / "done.json").is_file()
        assert (root / "state" / f"train__{c.train}.done.json").is_file()
    # a new sweep that shares one of those trainings with another protocol reuses it too
    again = write_spec(tmp_path, name="again", axes={"train.seed": [0], "align.weight": [0.5]}, slots=("a100",),
                       extra={"protocol": {"seeds": [1], "device_slots": ["a100"]}})
    r = launch(again, profile, root, STANDINS)
    assert not [k for k in r["submitted"] if k.startswith("train/")], r["submitted"]
    assert {s["state"] for s in wait_all("again", root, timeout=60).values()} == {"done"}


@pytest.fixture
def dry_pair(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    paper_datasets(tmp_path)
    root = tmp_path / "sweeps"
    return root, {name: dry_spec(name, root)[0] for name in ("paper-main", "paper-students")}


@pytest.mark.slow  # 15 s: .ci/run runs it in its slow group
def test_paper_main_and_students_share_their_gr1_trainings_in_a_dry_run(dry_pair, tmp_path, capsys):
    """paper-students' 0.8B RoboCasa-GR1 cells are paper-main's GR1 cells under another protocol: under
    one root each of those trainings runs once, and Tables II and IV both find its evaluations."""
    root, specs = dry_pair
    cells = {name: plan_cells(load_spec(path)) for name, path in specs.items()}
    main_trains = {c.train for c in cells["paper-main"]}
    shared = [c for c in cells["paper-students"] if c.train in main_trains]
    assert [c.name for c in shared] == ["student=qwen35-0.8b,weight=0", "student=qwen35-0.8b,weight=0.5"]
    profile = write_profile(tmp_path)
    launch(specs["paper-main"], profile, root, STANDINS)
    assert {s["state"] for s in wait_all("paper-main-dry", root, timeout=180).values()} == {"done"}
    r = launch(specs["paper-students"], profile, root, STANDINS)
    trained = [k for k in r["submitted"] if k.startswith("train/")]
    assert len(trained) == 4 and not {k.split("/")[1] for k in trained} & main_trains, trained
    assert {s["state"] for s in wait_all("paper-students-dry", root, timeout=180).values()} == {"done"}
    for c in shared:  # one job (of two tasks, the dry run's data-parallel training) trained it
        lines = (root / "state" / f"train__{c.train}.done.attempts.jsonl").read_text().splitlines()
        assert len({json.loads(line)["job_id"] for line in lines}) == 1, lines
    capsys.readouterr()
    assert thaw(["tables", "--results", str(root / "results"), "--out", str(tmp_path / "t"), "--dry-runs",
                 "--table", "II", "--table", "IV"]) == 0
    gr1 = (tmp_path / "t" / "table_II.md").read_text()
    students = (tmp_path / "t" / "table_IV.md").read_text()
    assert "no runs" not in gr1.split("| Ours")[1], gr1
    qwen = next(line for line in students.splitlines() if line.startswith("| Qwen3.5-VL"))
    assert "no runs" not in qwen, students


@pytest.mark.slow
def test_a_dry_run_of_every_paper_spec_fills_every_table_row(tmp_path, monkeypatch, capsys):
    """All five paper specs dry-run under one root (stand-in stages: the graph, ids and tables are what is
    checked here): every row of Tables I, II, IV, V and VI that sweeps fill has runs. Each dry cell keeps
    what tells the paper's cells apart: Table V's quarter schedule is another training than Table IV's
    full one, and multi-GPU stages keep several tasks."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    paper_datasets(tmp_path)
    root, profile = tmp_path / "sweeps", write_profile(tmp_path)
    trainings: dict[str, set] = {}
    for name in ("paper-main", "paper-students", "paper-layer", "paper-teacher", "paper-lambda"):
        path, _ = dry_spec(name, root)
        spec = load_spec(path)
        assert spec.resources["train"] == {"tasks_per_node": 2} and spec.resources["cache"] == {"tasks_per_node": 2}
        trainings[name] = {c.train for c in plan_cells(spec)}
        launch(path, profile, root, STANDINS)
        assert {s["state"] for s in wait_all(f"{name}-dry", root, timeout=300).values()} == {"done"}, name
    assert not trainings["paper-layer"] & trainings["paper-students"]  # 2 dry steps against 8
    assert len(trainings["paper-students"] & trainings["paper-main"]) == 2
    capsys.readouterr()
    assert thaw(["tables", "--results", str(root / "results"), "--out", str(tmp_path / "t"), "--dry-runs"]) == 0
    for table in ("I", "II", "IV", "V", "VI"):
        ours = [line for line in (tmp_path / "t" / f"table_{table}_reproduced.md").read_text().splitlines()
                if line.startswith("| ") and "re-evaluated" not in line and not line.startswith("| Row")]
        assert ours and not [line for line in ours if "no runs" in line], (table, ours)


def test_the_plans_shortcuts_give_what_the_definitions_give():
    """plan_cells builds, checks and hashes each distinct config section once (a 10^4-cell plan must);
    every cell's config, cell id, train id and eval id are what the plain definitions give."""
    from harness.config import config_to_dict, from_dict, validate
    from harness.config_schema import RunConfig
    from sweeps.cells import _cache_key, cell_id, eval_id, train_id
    from sweeps.spec import list_specs, parse_spec
    from sweeps.timing import synthetic_spec

    specs = [load_spec(name) for name in list_specs()] + [parse_spec(synthetic_spec(40), "<bench>")]
    for spec in specs:
        for c in plan_cells(spec):
            cfg = from_dict(RunConfig, c.config)
            validate(cfg)
            assert config_to_dict(cfg) == c.config, (spec.name, c.name)
            assert c.id == cell_id(c.config) and c.train == train_id(c.config, c.cache), (spec.name, c.name)
            assert c.evaluation == eval_id(c.train, c.config), (spec.name, c.name)
            assert c.cache == _cache_key(spec, cfg, c.name), (spec.name, c.name)  # made once per plan there


def test_a_manifest_written_before_schema_2_is_read_and_relaunched(tmp_path, monkeypatch):
    """Manifests of schema 1 held every node's config inline with absolute paths: read as they are,
    and a launch on them submits nothing that is done (then writes schema 2)."""
    from sweeps.manifest import SCHEMA, read_manifest

    monkeypatch.setenv("THAW_STANDIN_SLEEP", "0")
    root, profile = tmp_path / "root", write_profile(tmp_path)
    spec = write_spec(tmp_path, name="s1", axes={"train.seed": [0], "align.weight": [0.0, 0.5]})
    launch(spec, profile, root, STANDINS)
    assert {s["state"] for s in wait_all("s1", root, timeout=120).values()} == {"done"}
    path = root / "s1" / "manifest.json"
    full = read_manifest(path)
    old = {**full, "schema": 1}
    path.write_text(json.dumps(old, indent=2, sort_keys=True))
    again = read_manifest(path)
    assert again["nodes"] == full["nodes"] and again["jobs"] == full["jobs"]
    assert launch(spec, profile, root, STANDINS)["submitted"] == []
    on_disk = json.loads(path.read_text())
    assert on_disk["schema"] == SCHEMA and "sections" in on_disk
    assert read_manifest(path)["nodes"] == full["nodes"]


def _planned_manifest(root: Path, cells: int = 8):
    from sweeps.graph import build_graph, sweep_paths
    from sweeps.manifest import new_manifest
    from sweeps.profiles import load_profile
    from sweeps.spec import parse_spec
    from sweeps.timing import synthetic_spec

    spec = parse_spec(synthetic_spec(cells), "<bench>")
    planned = plan_cells(spec)
    graph = build_graph(spec, planned, load_profile("local"), root, STANDIN_TARGETS)
    return new_manifest(spec, planned, load_profile("local"), graph), sweep_paths(root, spec.name)["manifest"]


def test_a_manifest_reads_back_as_written_under_a_root_json_escapes_and_after_the_root_moves(tmp_path):
    """Paths under the root are stored relative to it in every field (a section's cache path too), so a
    moved root reads with its new paths; a root whose name JSON escapes, and text that quotes the root
    inside a longer string, read back unchanged."""
    import shutil

    from sweeps.manifest import read_manifest, write_manifest

    root = tmp_path / 'ro"ot \\ é'
    manifest, path = _planned_manifest(root)
    first = next(iter(manifest["nodes"].values()))
    quoted = f'see "{root}/runs" and \\"{root}/x'
    first["kwargs"]["config"]["description"] = quoted  # shared by that cell's nodes
    expected = json.loads(json.dumps(manifest))
    write_manifest(path, manifest)
    assert json.loads(json.dumps(manifest)) == expected  # writing leaves the manifest in memory as it was
    text = path.read_text()
    assert json.dumps(str(root) + "/runs/")[:-1] not in text  # every path under the root is relative
    back = read_manifest(path)
    assert back["nodes"] == expected["nodes"]
    trains = [n for n in back["nodes"].values() if n["stage"] == "train"]
    assert all(n["kwargs"]["config"]["align"]["cache"].startswith(f"{root}/caches/") for n in trains)

    moved = tmp_path / "moved"
    shutil.copytree(root, moved)
    again = read_manifest(moved / path.relative_to(root))
    assert all(n["done_file"].startswith(f"{moved}/") for n in again["nodes"].values())
    assert all(n["kwargs"]["config"]["align"]["cache"].startswith(f"{moved}/caches/")
               for n in again["nodes"].values() if n["stage"] == "train")
    # text that only mentions the root is not a path of the root: it reads as it was written
    assert {n["kwargs"]["config"]["description"] for n in again["nodes"].values()
            if n["kwargs"].get("config", {}).get("description", "").startswith("see")} == {quoted}


def test_a_value_that_looks_like_a_relative_manifest_path_is_refused_in_one_line(tmp_path):
    from sweeps.manifest import write_manifest
    from sweeps.spec import SpecError

    manifest, path = _planned_manifest(tmp_path / "root", cells=2)
    next(iter(manifest["nodes"].values()))["kwargs"]["config"]["description"] = "@/not-a-path"
    with pytest.raises(SpecError, match="reserves for paths under its results root") as err:
        write_manifest(path, manifest)
    assert "\n" not in str(err.value) and not path.exists()
