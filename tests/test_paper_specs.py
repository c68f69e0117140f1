"""Every cell of every paper sweep at the paper's shapes, checked key by key against the paper's text.

The expected values below are written from the paper (Sec. III-IV and Tables I-VI), not read from
the harness, so a spec, preset or benchmark record that drifts fails here with the cell and key.
Where the paper is silent (step limits, replan interval) the cell must carry its benchmark's
reference setting as the benchmark record states it.
"""

from pathlib import Path

import pytest
import yaml

from harness.benchmarks.records import get
from sweeps.cells import plan_cells
from sweeps.spec import list_specs, load_spec

# Sec. IV-A: LIBERO, two camera views, 50 episodes per task (500 trials per suite), four suites;
# RoboCasa-GR1: a single ego camera, 29-D action, 58-D state, 20 episodes per environment.
BENCHMARK = {
    "libero": {"model.views": ["agentview", "wrist"], "model.head.state_dim": 8, "model.head.action_dim": 7,
               "eval.episodes_per_task": 50, "eval.tasks": []},
    "robocasa-gr1": {"model.views": ["ego"], "model.head.state_dim": 58, "model.head.action_dim": 29,
                     "eval.episodes_per_task": 20, "eval.tasks": [], "data.state_sin_cos": True},
}
# Sec. III-C and Table VI: which layer of each teacher is read and its per-view width D_t
TEACHER = {"cosmos3-nano": {"layer": 24, "dim": 4096}, "fast-wam": {"layer": 15, "dim": 3072},
           "vjepa2-ac": {"layer": None, "dim": 1024}}
FOUR_RUNS = {"eval.seeds": [0, 1], "eval.device_slots": ["a100", "rtx5090"]}  # 2 seeds x 2 GPU types
ONE_A100 = {"eval.seeds": [0], "eval.device_slots": ["a100"]}  # "scored only once on A100"
STUDENTS = {"qwen35-0.8b": "qwen3_5", "internvl-1b": "internvl", "qwen3vl-4b": "qwen3_vl"}  # Table IV
FULL_STEPS = 30000  # the main schedule; Table V runs a quarter of it


def expected(spec_name: str, cell) -> dict:
    """The paper's value of every key that matters for this cell."""
    bench = cell.get("data.benchmark")
    want = {**BENCHMARK[bench], "train.batch_size": 256, "align.layer": "final", "model.backbone.family": "qwen3_5",
            "train.steps": FULL_STEPS}
    weight = cell.get("align.weight")
    if spec_name == "paper-main":  # Tables I and II: both benchmarks, with and without the term
        want.update({**FOUR_RUNS, "align.weight": 0.5 if cell.labels["weight"] == "0.5" else 0.0,
                                "data.benchmark": {"libero": "libero", "gr1": "robocasa-gr1"}[cell.labels["benchmark"]],
                                "align.teacher": "cosmos3-nano"})
    elif spec_name == "paper-students":  # Table IV: RoboCasa-GR1, w/o and with, one A100 run
        want.update({**ONE_A100, "data.benchmark": "robocasa-gr1", "align.teacher": "cosmos3-nano",
                               "model.backbone.family": STUDENTS[cell.labels["student"]],
                               "align.weight": 0.5 if cell.labels["weight"] == "0.5" else 0.0})
    elif spec_name == "paper-layer":  # Table V: 1/3, 1/2, 2/3, final; quarter schedule; one A100 run
        want.update({**ONE_A100, "data.benchmark": "robocasa-gr1", "align.teacher": "cosmos3-nano", "align.weight": 0.5,
                               "align.layer": cell.labels["layer"], "train.steps": FULL_STEPS // 4})
    elif spec_name == "paper-teacher":  # Table VI: LIBERO, distilled, three teachers, four runs
        want.update({**FOUR_RUNS, "data.benchmark": "libero", "align.weight": 0.5, "align.teacher": cell.labels["teacher"]})
    elif spec_name == "paper-lambda":  # lambda bracket around the paper's 0.5 on RoboCasa-GR1
        want.update({**FOUR_RUNS, "data.benchmark": "robocasa-gr1", "align.teacher": "cosmos3-nano",
                                "align.weight": float(cell.labels["weight"])})
    else:
        raise AssertionError(f"{spec_name}: a paper spec this test does not know; add its expected values")
    if weight > 0:
        want["align.teacher_dim"] = TEACHER[want["align.teacher"]]["dim"]
    # what the paper leaves to the benchmark's reference setup
    record = get(want["data.benchmark"])
    want.update({"eval.replan_every": record.replan_every, "eval.max_steps": record.max_steps,
                 "data.camera_keys": list(record.camera_keys)})
    return want


def mismatches(spec) -> list[str]:
    """One line per (cell, key) where the planned config is not the paper's."""
    out = []
    for cell in plan_cells(spec):
        for key, want in expected(spec.name, cell).items():
            have = cell.get(key)
            if have != want and not (key == "align.layer" and str(have) == str(want)):
                out.append(f"{spec.name}: cell {cell.name}: {key} is {have!r}, the paper's is {want!r}")
        if cell.cache is not None:  # the teacher layer each cache reads (Sec. III-C, Table VI)
            want_layer = TEACHER[cell.cache.teacher]["layer"]
            if cell.cache.layer != want_layer:
                out.append(f"{spec.name}: cell {cell.name}: teacher {cell.cache.teacher} is read at layer "
                           f"{cell.cache.layer!r}, the paper's is {want_layer!r}")
    return out


PAPER_SPECS = sorted(n for n in list_specs() if n.startswith("paper-"))


def test_every_paper_spec_is_checked():
    assert PAPER_SPECS == ["paper-lambda", "paper-layer", "paper-main", "paper-students", "paper-teacher"]


@pytest.mark.parametrize("name", PAPER_SPECS)
def test_paper_spec_cells_have_the_papers_shapes(name):
    assert mismatches(load_spec(name)) == []


@pytest.mark.parametrize("key, value, message", [
    ("eval.episodes_per_task", 10, "eval.episodes_per_task is 10, the paper's is 50"),
    ("model.views", ["agentview"], "model.views is ['agentview'], the paper's is ['agentview', 'wrist']"),
])
def test_a_wrong_cell_is_named_with_its_key(tmp_path: Path, key, value, message):
    data = yaml.safe_load(list_specs()["paper-main"].read_text())
    data["include"] = [{"data.benchmark": "libero", "data.dataset": "datasets/libero", "align.weight": 0.5,
                        "train.seed": 1, key: value}]
    (tmp_path / "paper-main.yaml").write_text(yaml.safe_dump(data))
    spec = load_spec(tmp_path / "paper-main.yaml")
    found = mismatches(spec)
    assert len(found) == 1 and message in found[0] and found[0].startswith("paper-main: cell weight=0.5,benchmark=libero,"), found


def test_a_wrong_teacher_layer_is_named(tmp_path: Path):
    data = yaml.safe_load(list_specs()["paper-teacher"].read_text())
    data["teachers"]["fast-wam"]["layer"] = 30
    (tmp_path / "paper-teacher.yaml").write_text(yaml.safe_dump(data))
    found = mismatches(load_spec(tmp_path / "paper-teacher.yaml"))
    assert found == ["paper-teacher: cell teacher=fast-wam: teacher fast-wam is read at layer 30, the paper's is 15"]
