import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
if "THAW_SCENE_CACHE" not in os.environ:
    # compiled scenes kept for this run only (its subprocesses inherit it): tests never read a
    # cache another run wrote, and leave none in the user's home
    import atexit
    import shutil
    import tempfile

    _scenes = tempfile.mkdtemp(prefix="thaw-scenes-")
    os.environ["THAW_SCENE_CACHE"] = _scenes
    atexit.register(shutil.rmtree, _scenes, True)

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
