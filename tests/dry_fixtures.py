"""What a paper-main dry run needs and what it must show: datasets in the paper benchmarks' own
layouts at the paths the spec names, and the checks every dry run (local or SLURM) passes."""

import json
from pathlib import Path

from lerobot_fixtures import make_episodes, write_gr1, write_v2

from harness.config import result_keys
from harness.results import iter_run_dirs, read_eval, read_run
from sweeps.cells import plan_cells
from sweeps.dry import SHRINK, dry_steps
from sweeps.launch import find_manifest
from sweeps.spec import load_spec

# the keys a dry run must keep exactly as the paper cell has them
KEPT = ("data.benchmark", "data.camera_keys", "data.state_parts", "data.action_parts", "data.state_sin_cos",
        "model.views", "model.head.state_dim", "model.head.action_dim", "model.head.chunk", "model.head.flow_steps",
        "model.backbone.family", "align.weight", "align.layer", "align.teacher", "eval.seeds", "eval.device_slots",
        "eval.replan_every", "eval.max_steps", "eval.tasks")


def paper_datasets(cwd: Path) -> None:
    """datasets/libero (StarVLA's LIBERO layout: image + wrist_image, 8-D state, 7-D action) and
    datasets/robocasa-gr1 (GR00T's GR1 layout: ego view, 44-D joints in named parts), where
    paper-main reads them."""
    write_v2(cwd / "datasets/libero", make_episodes(lengths=(6, 9), size=32), starvla=True)
    write_gr1(cwd / "datasets/robocasa-gr1")


def check_dry_run(root: Path, spec_name: str = "paper-main") -> dict:
    """Assert what a dry run promises; -> {(cell, seed, slot): node} of its evaluations."""
    _, manifest = find_manifest(f"{spec_name}-dry", root)
    real = {c.name: c for c in plan_cells(load_spec(spec_name))}
    trainings = [n for n in manifest["nodes"].values() if n["stage"] == "train"]
    dry = {c["name"]: next(n for n in trainings if cid in n["cells"])["kwargs"]["config"]
           for cid, c in manifest["cells"].items()}
    assert dry.keys() == real.keys()
    for name, config in dry.items():
        flat, paper = result_keys(config), result_keys(real[name].config)
        for key in KEPT:
            assert flat.get(key) == paper.get(key), (name, key, flat.get(key), paper.get(key))
        for key, value in SHRINK.items():
            if key in flat:
                assert flat[key] == value, (name, key)
        assert flat["train.steps"] == dry_steps(paper["train.steps"]), name  # in proportion to the paper's
        assert f"paper_cell={real[name].id}" in config["track"]["tags"] and "dry_run=1" in config["track"]["tags"]
    # every teacher cache holds the paper teacher's width
    for key, node in manifest["nodes"].items():
        if key.startswith("cache/"):
            meta = json.loads((Path(node["kwargs"]["out"]) / "meta.json").read_text())
            assert meta["teacher_dim"] == 4096 and meta["views"] in (["agentview", "wrist"], ["ego"]), meta
    ran = {}
    for d in iter_run_dirs(root / "results"):
        run, ev = read_run(d), read_eval(d)
        assert run.tags["dry_run"] == "1" and run.tags["paper_cell"] in {c.id for c in real.values()}
        if run.tags.get("standin"):  # the benchmark's environment was absent: recorded, with why
            assert "environment" in run.tags["standin_reason"]
        ran[(run.tags["cell"], ev.eval_seed, ev.device_slot)] = ev.device.get("node")
    assert len(ran) == sum(len(real[n].protocol) for n in real) == 16
    return ran
