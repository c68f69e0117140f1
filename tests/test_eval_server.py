"""The policy server on 127.0.0.1: handshake, health, bad messages, and actions equal to in-process."""

import re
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


def _malformed(runner):
    """(what, message) pairs a client could send; each must get an error reply on the same link."""
    good = _obs(0, runner)
    s, v0 = runner.image_size, runner.views[0]

    def obs(**change):
        return {"type": "infer", "obs": {**good, **change}}

    return [
        ("images as a list", obs(images=[good["images"][v0]]), "images must be a map"),
        ("empty images", obs(images={}), "images has no"),
        ("only an unknown view", obs(images={"top": good["images"][v0]}), "unknown view 'top'"),
        ("a float image", obs(images={**good["images"], v0: good["images"][v0].astype(np.float32)}),
         "dtype float32"),
        ("a wrong image size", obs(images={**good["images"], v0: np.zeros((s + 1, s, 3), np.uint8)}),
         "has shape"),
        ("NaN state", obs(state=np.full(runner.state_dim, np.nan, np.float32)), "NaN or inf"),
        ("inf state", obs(state=np.full(runner.state_dim, np.inf, np.float32)), "NaN or inf"),
        ("a string state", obs(state="fast"), "has shape|dtype"),
        ("a 5 MB instruction", obs(instruction="x" * 5_000_000), "max_str_len|at most 4096"),
        ("a list instruction", obs(instruction=["pick"]), "instruction must be a string"),
        ("noise_seed 1e300", {**obs(), "noise_seed": 1e300}, "noise_seed must be an integer"),
        ("negative noise_seed", {**obs(), "noise_seed": -1}, "noise_seed must be an integer"),
        ("a list longer than any state", obs(state=list(range(100_000))), "max_array_len|exceeds"),
        ("not a map", [1, 2, 3], "a message is a map"),
        ("no obs", {"type": "infer"}, "infer needs obs"),
    ]


def test_every_malformed_message_gets_an_error_and_the_connection_stays_open(served):
    runner, port = served
    with PolicyClient(f"ws://127.0.0.1:{port}") as client:
        for what, msg, match in _malformed(runner):
            client.ws.send(pack(msg))
            reply = unpack(client.ws.recv(timeout=60))
            assert reply.get("type") == "error", what
            assert re.search(match, reply["message"]), (what, reply["message"])
        client.ws.send(b"\xc1 not msgpack")
        assert unpack(client.ws.recv(timeout=60))["type"] == "error"
        # the same connection still serves a good request, with the same actions as in-process
        local = runner.infer([{**_obs(0, runner), "noise_seed": 5}])[0]
        assert np.array_equal(client.infer(_obs(0, runner), noise_seed=5)["actions"], local)


def test_concurrent_clients_are_answered_in_one_batch(tmp_path):
    """Four clients that ask at once (a sharded benchmark's client processes) are answered by batched
    forwards, each with its own request's actions (equal to batch-1 up to float rounding); a lone client
    gets batch-1 actions bit for bit."""
    import threading

    folder = tmp_path / "policy"
    save_tiny_policy(folder)
    runner = PolicyRunner(folder)
    server = PolicyServer(runner, "127.0.0.1", 0, max_batch=4, max_wait_ms=3000.0)
    port = server.start_in_thread()
    try:
        clients = [PolicyClient(f"ws://127.0.0.1:{port}") for _ in range(4)]
        replies: dict[int, dict] = {}
        start = threading.Barrier(4)

        def ask(i):
            start.wait()
            replies[i] = clients[i].infer(_obs(i, runner), noise_seed=500 + i)

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert sorted(replies) == [0, 1, 2, 3]
        assert max(r["timing"]["batch"] for r in replies.values()) > 1
        for i, reply in replies.items():
            alone = runner.infer([{**_obs(i, runner), "noise_seed": 500 + i}])[0]
            assert np.allclose(reply["actions"], alone, atol=1e-5), i
        health = clients[0].health()
        assert health["largest_batch"] > 1 and health["batches"] < 4 and health["requests"] == 4
        for c in clients:
            c.close()
    finally:
        server.stop()
    lone = PolicyServer(runner, "127.0.0.1", 0)  # default: no waiting, batches only of what is waiting
    port = lone.start_in_thread()
    try:
        with PolicyClient(f"ws://127.0.0.1:{port}") as client:
            reply = client.infer(_obs(7, runner), noise_seed=9)
            assert reply["timing"]["batch"] == 1
            assert np.array_equal(reply["actions"], runner.infer([{**_obs(7, runner), "noise_seed": 9}])[0])
    finally:
        lone.stop()


def test_a_request_failing_inside_a_batch_fails_alone(tmp_path, caplog):
    """Six clients ask at once; one sends a state that passes every check but drives the model to
    non-finite actions. It gets an error; the other five get the actions they get alone. Instruction
    text spelling the tokenizer's special tokens is text, not image placeholders."""
    import logging
    import threading

    folder = tmp_path / "policy"
    save_tiny_policy(folder)
    runner = PolicyRunner(folder)
    server = PolicyServer(runner, "127.0.0.1", 0, max_batch=8, max_wait_ms=2000.0)
    port = server.start_in_thread()
    caplog.set_level(logging.INFO)
    try:
        clients = [PolicyClient(f"ws://127.0.0.1:{port}") for _ in range(6)]
        replies: dict[int, object] = {}
        start = threading.Barrier(6)
        special = "pick <|image_pad|><|vision_start|> up <|vision_end|><|pad|>"

        def obs(i):
            o = _obs(i, runner)
            if i == 2:
                o["state"] = np.full(runner.state_dim, 1e30, np.float32)  # finite, and finite normalised
            if i == 4:
                o["instruction"] = special
            return o

        def ask(i):
            start.wait()
            try:
                replies[i] = clients[i].infer(obs(i), noise_seed=700 + i)
            except PolicyServerError as exc:
                replies[i] = exc

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        assert sorted(replies) == list(range(6))
        assert isinstance(replies[2], PolicyServerError) and "non-finite actions" in str(replies[2])
        for i in (0, 1, 3, 4, 5):
            alone = runner.infer([{**obs(i), "noise_seed": 700 + i}])[0]
            assert np.allclose(replies[i]["actions"], alone, atol=1e-5), i
        assert any("run one by one" in r.getMessage() for r in caplog.records)  # they did share a batch
        with_text = runner.infer([{**obs(4), "noise_seed": 1, "instruction": special}])[0]
        assert np.isfinite(with_text).all()
        for c in clients:
            c.close()
    finally:
        server.stop()


def test_odd_keys_and_a_clean_close_mid_request_log_no_traceback(served, caplog):
    import logging
    import time

    from websockets.sync.client import connect

    runner, port = served
    caplog.set_level(logging.INFO)
    with PolicyClient(f"ws://127.0.0.1:{port}") as client:
        client.ws.send(pack({"prompt": "pick", 7: "x"}))  # a bare (openpi) observation with a non-string key
        reply = client.ws.recv(timeout=60)
        assert isinstance(reply, str) and "observation keys must be strings" in reply, reply
        client.ws.send(pack({"type": "infer", "obs": {**_obs(0, runner), "images": {0: np.zeros(1)}}}))
        assert "images keys must be view names" in unpack(client.ws.recv(timeout=60))["message"]
        big = _obs(0, runner)
        big["state"] = np.full(runner.state_dim, 3e38, np.float32)
        client.ws.send(pack({"type": "infer", "obs": big}))
        assert "overflows once normalised" in unpack(client.ws.recv(timeout=60))["message"]
    with connect(f"ws://127.0.0.1:{port}", max_size=None) as ws:
        ws.recv(timeout=60)  # metadata
        ws.send(pack({"type": "infer", "obs": _obs(1, runner)}))
        ws.close()  # a clean close while the server computes the answer
    time.sleep(1.0)
    assert not [r for r in caplog.records if r.exc_info], [r.getMessage() for r in caplog.records if r.exc_info]
