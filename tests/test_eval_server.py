"""The policy server on 127.0.0.1: handshake, health, bad messages, and actions equal to in-process."""

import urllib.request

import numpy as np
import pytest
from eval_fixtures import save_tiny_policy

from harness.eval.client import PolicyClient, PolicyServerError
from harness.eval.policies import PolicyRunner
from harness.eval.server import PolicyServer
from harness.eval.wire import pack, unpack


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policy")
    save_tiny_policy(folder)
    runner = PolicyRunner(folder)
    server = PolicyServer(runner, "127.0.0.1", 0)
    port = server.start_in_thread()
    yield runner, port
    server.stop()


def _obs(seed, runner):
    rng = np.random.default_rng(seed)
    s = runner.image_size
    return {"images": {v: rng.integers(0, 256, (s, s, 3), dtype=np.uint8) for v in runner.views},
            "state": rng.normal(size=runner.state_dim).astype(np.float32), "instruction": "pick up the red cube"}


def test_wire_round_trips_arrays_bit_exactly():
    x = {"a": np.arange(12, dtype=np.float32).reshape(3, 4) / 7, "b": [np.uint8(3)], "s": "x"}
    y = unpack(pack(x))
    assert y["a"].dtype == np.float32 and np.array_equal(y["a"], x["a"]) and y["b"] == [3] and y["s"] == "x"


def test_server_actions_equal_in_process_actions(served):
    runner, port = served
    with PolicyClient(f"ws://127.0.0.1:{port}") as client:
        meta = client.metadata
        assert (meta["chunk"], meta["action_dim"], meta["state_dim"]) == (runner.chunk, 7, 9)
        assert meta["views"] == list(runner.views)
        for seed in range(3):
            obs = _obs(seed, runner)
            local = runner.infer([{**obs, "noise_seed": 100 + seed}])[0]
            remote = client.infer(obs, noise_seed=100 + seed)
            assert remote["actions"].shape == (runner.chunk, 7)
            assert np.array_equal(remote["actions"], local)
            assert remote["timing"]["infer_ms"] > 0 and remote["timing"]["round_trip_ms"] >= remote["timing"]["server_ms"]
        # batched in-process requests give the same actions as one at a time
        batch = runner.infer([{**_obs(s, runner), "noise_seed": 100 + s} for s in range(3)])
        one = client.infer(_obs(1, runner), noise_seed=101)["actions"]
        assert np.allclose(batch[1], one, atol=1e-5)
        assert client.health()["ok"] and client.health()["requests"] >= 4


def test_server_rejects_bad_messages_and_stays_up(served):
    runner, port = served
    with PolicyClient(f"ws://127.0.0.1:{port}") as client:
        bad = _obs(0, runner)
        bad["state"] = np.zeros(3, np.float32)
        with pytest.raises(PolicyServerError, match=r"state has shape \(3,\).*\(9,\)"):
            client.infer(bad)
        with pytest.raises(PolicyServerError, match="unknown message type 'fly'"):
            client._call({"type": "fly"})
        assert client.infer(_obs(0, runner))["actions"].shape == (runner.chunk, 7)
    body = urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10).read()
    assert body == b"ok\n"
