"""openpi's clients at their defaults: images of another size resized with padding (as openpi's
policies do) or refused with the size to use, the replan interval stated, episode markers answered."""

import numpy as np
import pytest
from eval_fixtures import save_tiny_policy

from harness.eval.client import PolicyClient
from harness.eval.openpi_compat import resize_with_pad
from harness.eval.policies import PolicyRunner
from harness.eval.server import PolicyServer
from harness.eval.wire import pack, unpack


def test_resize_with_pad_keeps_aspect_and_centres_on_black():
    img = np.full((100, 200, 3), 200, np.uint8)  # wide: scaled to 32x16, padded 8 rows above and below
    out = resize_with_pad(img, 32)
    assert out.shape == (32, 32, 3) and out.dtype == np.uint8
    assert (out[:8] == 0).all() and (out[24:] == 0).all() and (out[8:24] == 200).all()
    square = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)
    assert resize_with_pad(square, 64).shape == (64, 64, 3)
    assert resize_with_pad(square, 224) is square


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policy")
    save_tiny_policy(folder)
    return PolicyRunner(folder)


def _openpi_obs(runner, size, seed=0):
    rng = np.random.default_rng(seed)
    return {"observation/image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "observation/wrist_image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "observation/state": rng.normal(size=runner.state_dim).astype(np.float32), "prompt": "pick up the cube"}


def _ask(port, msg):
    with PolicyClient(f"ws://127.0.0.1:{port}") as client:
        client.ws.send(pack(msg))
        reply = client.ws.recv(timeout=60)
        return client.metadata, (reply if isinstance(reply, str) else unpack(reply))


@pytest.mark.parametrize("resize", [True, False])
def test_openpi_observation_of_another_size(runner, resize):
    server = PolicyServer(runner, "127.0.0.1", 0, resize_images=resize)
    port = server.start_in_thread()
    try:
        s = runner.image_size
        obs = _openpi_obs(runner, 224)
        meta, reply = _ask(port, {**obs, "noise_seed": 3})
        assert meta["replan_steps_max"] == runner.chunk == meta["chunk"]
        if not resize:
            assert meta["image_resize"] is None
            assert isinstance(reply, str) and f"224x224, the policy takes {s}x{s}" in reply
            assert f"--args.resize-size {s}" in reply
            return
        assert meta["image_resize"] == "resize_with_pad"
        views = list(runner.views)
        local = runner.infer([{"images": {views[0]: resize_with_pad(obs["observation/image"], s),
                                          "wrist": resize_with_pad(obs["observation/wrist_image"], s)},
                               "state": obs["observation/state"], "instruction": obs["prompt"], "noise_seed": 3}])[0]
        assert np.array_equal(reply["actions"], local)
        # the harness's own request format stays exact: a wrong size is an error, never resized
        _, typed = _ask(port, {"type": "infer", "obs": {"images": {views[0]: obs["observation/image"],
                                                                   "wrist": obs["observation/wrist_image"]},
                                                        "state": obs["observation/state"], "instruction": "x"}})
        assert typed["type"] == "error" and "has shape (224, 224, 3)" in typed["message"]
    finally:
        server.stop()


def test_episode_markers_are_acknowledged_on_the_same_link(runner):
    server = PolicyServer(runner, "127.0.0.1", 0)
    port = server.start_in_thread()
    try:
        with PolicyClient(f"ws://127.0.0.1:{port}") as client:
            for kind in ("episode_start", "reset", "episode_end"):
                client.ws.send(pack({"type": kind}))
                assert unpack(client.ws.recv(timeout=60)) == {"type": kind, "ok": True}
            client.ws.send(pack(_openpi_obs(runner, runner.image_size)))
            assert unpack(client.ws.recv(timeout=60))["actions"].shape == (runner.chunk, 7)
    finally:
        server.stop()
