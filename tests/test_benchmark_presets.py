"""Benchmark presets carry each benchmark's interface, and the RoboCasa-GR1 registry is the paper's."""

import pytest

from harness.benchmarks import libero, robocasa
from harness.config import load_config
from harness.errors import ThawError


@pytest.mark.parametrize("preset,benchmark,state,action,views", [
    ("tiny-gr1", "gr1-tabletop", 36, 24, ("ego",)),
    ("robocasa-gr1-tiny", "robocasa-gr1", robocasa.STATE_DIM, robocasa.ACTION_DIM, robocasa.VIEWS),
    ("paper-robocasa-gr1", "robocasa-gr1", 58, 29, ("ego",)),
    ("libero-tiny", "libero", libero.STATE_DIM, libero.ACTION_DIM, libero.VIEWS),
    ("paper-libero", "libero", 8, 7, ("agentview", "wrist")),
])
def test_preset_matches_its_benchmark(preset, benchmark, state, action, views):
    cfg = load_config(preset, overrides=["align.weight=0"])
    assert cfg.data.benchmark == benchmark and tuple(cfg.model.views) == views
    assert (cfg.model.head.state_dim, cfg.model.head.action_dim) == (state, action)


def test_robocasa_gr1_has_the_24_paper_environments():
    assert len(robocasa.TASKS) == len(set(robocasa.TASKS)) == 24
    assert robocasa.ACTION_DIM == 29 and robocasa.STATE_DIM == 58 and robocasa.EPISODES_PER_TASK == 20
    assert robocasa.env_id("PnPCupToDrawerClose") == "gr1_unified/PnPCupToDrawerClose_GR1ArmsAndWaistFourierHands_Env"
    with pytest.raises(ThawError, match="did you mean 'PnPCanToDrawerClose'"):
        robocasa.get_task("PnPCanToDrawerClosed")


def test_robocasa_missing_says_what_to_do():
    if robocasa.available():
        pytest.skip("robocasa is installed here")
    with pytest.raises(ThawError, match="thaw env robocasa-gr1"):
        robocasa.require()
