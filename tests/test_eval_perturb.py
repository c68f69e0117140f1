"""Perturbation variants change what the cameras see, not the physics of the scene."""

import numpy as np
import pytest

from harness.errors import ThawError
from harness.eval.perturb import check_perturbation, make_env


@pytest.fixture(scope="module")
def baseline():
    env = make_env("lift", "none", image_size=64, views=("agentview",))
    obs, _ = env.reset(7)
    env.close()
    return obs


@pytest.mark.parametrize("variant", ["camera", "lighting", "distractor"])
def test_variant_changes_pixels_not_state(variant, baseline):
    env = make_env("lift", variant, image_size=64, views=("agentview",))
    try:
        obs, _ = env.reset(7)
        diff = np.abs(obs["images"]["agentview"].astype(int) - baseline["images"]["agentview"].astype(int)).mean()
        assert diff > 1.0, f"{variant} should change the image (mean abs diff {diff:.2f})"
        assert np.allclose(obs["state"], baseline["state"])
        assert env.perturbation == variant
    finally:
        env.close()


def test_unknown_variant_lists_the_valid_ones():
    with pytest.raises(ThawError, match="did you mean 'camera'.*valid: none, camera, lighting, distractor"):
        check_perturbation("camra")
