"""The harness world model on a play corpus the test generates (robosuite frames): it must predict held-out
episodes' future frames clearly better than copying the present one, which the residual-only design did not."""

import dataclasses

import pytest

from harness.config import load_config
from harness.data.dataset import dataset_from_config
from harness.data.generate import GenerateSpec, generate
from harness.teachers.world_model import train_teacher


@pytest.mark.slow  # a small corpus and two short trainings: ~1 minute on a quiet 2-core machine
def test_world_model_beats_copying_the_present_on_held_out_play_episodes(tmp_path):
    cfg = load_config("tiny")
    spec = GenerateSpec.from_config(cfg, ("lift",), 8, 5, kind="play", max_steps=60)
    generate(tmp_path / "play", spec, workers=1, progress=False)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, dataset=str(tmp_path / "play")))
    ratio = {}
    for warp in (True, False):
        _, _, m = train_teacher(cfg, dataset_from_config(cfg), tmp_path / f"wm-{warp}", horizon=4, steps=300,
                                seed=3, warp=warp, progress=False)
        ratio[warp] = m["heldout_future_mse"] / m["heldout_copy_present"]
        for view, v in m["heldout_views"].items():
            print(f"warp={warp} {view}: {v['future_mse'] / v['copy_present']:.2f}x copy-the-present")
    print(ratio)
    assert ratio[True] < 0.8
    assert ratio[True] < ratio[False] - 0.1  # the flow is what buys it
