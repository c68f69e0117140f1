import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from helpers import TINY_PRESETS

torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture(params=list(TINY_PRESETS), ids=list(TINY_PRESETS))
def family_preset(request):
    return TINY_PRESETS[request.param]


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    """A tiny random-weight policy folder (with normalization), one per test module that asks for it."""
    from eval_fixtures import save_tiny_policy

    folder = tmp_path_factory.mktemp("policy")
    save_tiny_policy(folder)
    return str(folder)
