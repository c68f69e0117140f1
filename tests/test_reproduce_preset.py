"""`thaw config --preset tiny` shows what `thaw reproduce` runs: every size lives in the preset."""

import yaml

from harness.cli import main
from harness.config import config_to_dict, load_config, result_keys
from harness.teachers.world_model import FrameModel, WorldModelConfig, save_world_model
from reproduce.app import PRESETS, Reproduction


def test_thaw_config_prints_the_reproductions_sizes(capsys):
    assert main(["config", "--preset", "tiny"]) == 0
    cfg = yaml.safe_load(capsys.readouterr().out)
    assert cfg["train"]["steps"] == 5400 and cfg["train"]["lr"] == 1e-3  # not the 200 at 3e-4 of before
    assert cfg["data"]["tasks"] == ["lift", "stack", "can-to-bin"] and cfg["data"]["episodes_per_task"] == 24
    assert cfg["model"]["head"]["chunk"] == 16 and cfg["eval"]["replan_every"] == 8
    assert cfg["eval"]["episodes_per_task"] == 16 and cfg["eval"]["seeds"] == [0, 1]
    assert cfg["eval"]["device_slots"] == ["local-a"]
    r = cfg["reproduce"]
    assert r["train_seeds"] == list(range(13)) and r["teacher_steps"] == 1000 and r["corpus_episodes_per_task"] == 12
    assert r["teacher_warp"] is True and r["teacher_horizon"] == 4 and r["teacher_seed"] == 0
    assert r["corpus_max_steps"] >= 212  # the longest demonstrations' later phases are in the corpus


def test_the_reproduction_sets_no_size_of_its_own(tmp_path):
    for name, preset in PRESETS.items():
        rep = Reproduction(name, tmp_path / name)
        cfg = load_config(preset.config)
        save_world_model(FrameModel(WorldModelConfig()), rep.teachers["thaw-wm"])
        spec = rep.spec()
        assert spec["base"] == preset.config
        # where things are, D_t (a fact of the trained teacher) and no wandb: nothing that sizes the run
        assert set(spec["set"]) == {"data.dataset", "eval.tasks", "align.teacher_dim", "track.wandb"}
        assert spec["set"]["eval.tasks"] == list(rep.tasks)
        assert spec["axes"]["train.seed"] == list(cfg.reproduce.train_seeds)
        assert spec["protocol"] == {"seeds": list(cfg.eval.seeds), "device_slots": list(cfg.eval.device_slots)}


def test_the_reproduce_section_leaves_a_runs_identity_alone():
    a = config_to_dict(load_config("tiny"))
    b = config_to_dict(load_config("tiny", overrides=["reproduce.teacher_steps=7", "reproduce.train_seeds=[3]"]))
    assert result_keys(a) == result_keys(b) and not any(k.startswith("reproduce") for k in result_keys(a))
