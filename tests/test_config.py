import dataclasses
import subprocess
import sys

import pytest

from harness.cli import main
from harness.config import list_presets, load_config
from harness.errors import ConfigError


def test_tiny_preset_and_overrides():
    cfg = load_config("tiny", overrides=["train.steps=7", "align.weight=0", "model.views=[front]", "align.layer=1/2"])
    assert cfg.name == "tiny"
    assert cfg.train.steps == 7 and cfg.align.weight == 0.0 and isinstance(cfg.align.weight, float)
    assert cfg.model.views == ("front",)
    assert cfg.align.layer == "1/2"
    assert cfg.model.backbone.family == "qwen3_vl"


def test_configs_are_frozen():
    cfg = load_config("tiny")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.steps = 3


def test_required_presets_exist_with_descriptions():
    presets = list_presets()
    for name in ("tiny", "paper-qwen35-0.8b", "paper-internvl-1b", "paper-qwen3vl-4b"):
        assert presets[name], name
    families = {n: load_config(n).model.backbone for n in ("paper-qwen35-0.8b", "paper-internvl-1b", "paper-qwen3vl-4b")}
    assert [b.family for b in families.values()] == ["qwen3_5", "internvl", "qwen3_vl"]
    assert all(b.weights for b in families.values())  # paper presets load weights from a folder


def test_preset_inheritance_merges_nested_keys():
    cfg = load_config("paper-qwen3vl-4b")
    assert cfg.model.backbone.family == "qwen3_vl"
    assert cfg.model.backbone.dtype == "bfloat16"  # inherited from the 0.8B preset
    assert cfg.align.teacher_dim == 4096


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.stpes=3", "unknown config key 'train.stpes' (did you mean 'train.steps'?)"),
        ("modle.views=[a]", "unknown config key 'modle' (did you mean 'model'?)"),
        ("train.steps=abc", "train.steps must be an integer, got 'abc'"),
        ("train.lr=fast", "train.lr must be a number"),
        ("model.backbone.family=qwen9", "model.backbone.family must be one of"),
        ("model.padding_side=lefty", "did you mean 'left'?"),
        ("align.weight=-1", "align.weight must be >= 0"),
        ("model.views=3", "model.views must be list of str"),
    ],
)
def test_bad_overrides_name_the_field(override, message):
    with pytest.raises(ConfigError) as info:
        load_config("tiny", overrides=[override])
    assert message in str(info.value)


def test_unknown_preset_suggests_nearest():
    with pytest.raises(ConfigError, match="did you mean 'tiny'"):
        load_config("tinny")


def test_yaml_file_layers_over_preset(tmp_path):
    f = tmp_path / "exp.yaml"
    f.write_text("train:\n  steps: 11\nalign:\n  weight: 0.25\n")
    cfg = load_config("tiny", file=f, overrides=["train.steps=12"])
    assert (cfg.train.steps, cfg.align.weight) == (12, 0.25)


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["config", "train.stpes=3"], "did you mean 'train.steps'"),
        (["config", "train.steps=abc"], "train.steps must be an integer"),
        (["init", "--preset", "paper-qwen35-0.8b", "--out", "OUT"], "is not a model folder"),
        (["init", "--out", "OUT", "align.layer=99"], "align.layer=99 is out of range"),
        (["init", "--out", "OUT", "model.head.layer=-9"], "model.head.layer=-9 is out of range"),
        (["config", "--preset", "nope"], "unknown preset 'nope'"),
        (["export", "MISSING", "OUT"], "is not a policy folder"),
    ],
)
def test_cli_bad_input_is_one_line_nonzero(argv, fragment, tmp_path, capsys):
    argv = [a.replace("OUT", str(tmp_path / "out")).replace("MISSING", str(tmp_path / "none")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and fragment in err, err
    assert "Traceback" not in err


def test_console_script_prints_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "config", "train.stpes=3"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "thaw: error: unknown config key 'train.stpes' (did you mean 'train.steps'?)"


def test_presets_command_lists_one_line_each(capsys):
    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(list_presets())
    assert any(line.startswith("tiny ") for line in lines)


def test_every_numeric_config_field_has_a_declared_range():
    from harness.config_ranges import RANGES, numeric_fields
    from harness.config_schema import RunConfig

    fields = set(numeric_fields(RunConfig))
    assert fields - set(RANGES) == set(), "give these fields a row in harness/config_ranges.RANGES"
    assert set(RANGES) - fields == set(), "these RANGES rows name no config field"
    for key, rng in RANGES.items():  # every preset's defaults sit inside the declared ranges
        assert rng.lo <= rng.hi, key
    for name in list_presets():
        load_config(name)
