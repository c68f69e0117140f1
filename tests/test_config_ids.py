"""A setting added to the schema renames no finished job: every result key outside the set the ids were
fixed with (tests/golden/id_keys.txt) is listed in harness.config.ADDED_KEYS with the value that computes
what runs did before it existed, and at that value it is left out of every id."""

import copy
import os
from pathlib import Path

import harness.config as hc
from harness.config import config_to_dict, load_config, result_keys
from sweeps.cells import cell_id, train_id

FIXED = Path(__file__).parent / "golden" / "id_keys.txt"


def test_every_result_key_is_one_the_ids_were_fixed_with_or_an_added_one():
    fixed = set(FIXED.read_text().split())
    for preset in sorted(p[:-5] for p in os.listdir(hc.PRESET_DIR) if p.endswith(".yaml")):
        keys = set(result_keys(config_to_dict(load_config(preset)))) | set(hc.ADDED_KEYS)
        new = sorted(k for k in keys - fixed if k not in hc.ADDED_KEYS)
        assert not new, (f"preset {preset}: result keys {new} are not in {FIXED.name}: list each in "
                         "harness.config.ADDED_KEYS with the value that computes what runs did before it, "
                         "so that adding it renames no finished job")


def test_an_added_key_at_its_old_behaviour_leaves_every_id_as_it_was(monkeypatch):
    before = config_to_dict(load_config("tiny"))
    after = copy.deepcopy(before)
    after["train"]["ema_decay"] = 0.0  # a setting a later schema adds; 0.0 = no averaging, as before it
    monkeypatch.setattr(hc, "ADDED_KEYS", {"train.ema_decay": 0.0})
    assert result_keys(after) == result_keys(before)
    assert cell_id(after) == cell_id(before) and train_id(after, None) == train_id(before, None)
    after["train"]["ema_decay"] = 0.999  # set to anything else it is a new training
    assert cell_id(after) != cell_id(before) and train_id(after, None) != train_id(before, None)
    monkeypatch.setattr(hc, "ADDED_KEYS", {})  # unlisted, the key would rename every job, even at 0.0
    after["train"]["ema_decay"] = 0.0
    assert cell_id(after) != cell_id(before)
