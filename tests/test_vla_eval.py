"""vla-eval's protocol served in-process (messages as vla-eval's codec writes them: string-keyed
arrays, PNG image maps) and vla-eval result files imported into the results store."""

import io
import json

import msgpack
import numpy as np
import pytest
from eval_fixtures import save_tiny_policy
from PIL import Image
from websockets.sync.client import connect

from analysis.load import load_results
from harness.cli import main as thaw
from harness.eval.episodes import stable_seed
from harness.eval.openpi_compat import resize_with_pad
from harness.eval.policies import PolicyRunner
from harness.eval.vla_eval_results import VlaEvalResultError, import_results
from harness.eval.vla_eval_server import VlaEvalServer


def _png(img):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return {"__image__": True, "format": "png", "data": buf.getvalue(), "shape": list(img.shape)}


def _arr(x):
    return {"__ndarray__": True, "data": x.tobytes(), "dtype": x.dtype.str, "shape": list(x.shape)}


def _send(ws, kind, payload, seq):
    ws.send(msgpack.packb({"type": kind, "payload": payload, "seq": seq, "timestamp": 0.0}, use_bin_type=True))


def _recv(ws):
    def hook(obj):
        if obj.get("__ndarray__"):
            return np.frombuffer(obj["data"], np.dtype(obj["dtype"])).reshape(obj["shape"])
        return obj
    return msgpack.unpackb(ws.recv(timeout=60), object_hook=hook, raw=False)


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policy")
    save_tiny_policy(folder)
    return PolicyRunner(folder)


def test_one_action_per_observation_from_the_served_chunk(runner):
    server = VlaEvalServer(runner, "127.0.0.1", 0, replan_steps=2)
    port = server.start_in_thread()
    rng = np.random.default_rng(0)
    imgs = {v: rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) for v in runner.views}
    state = rng.normal(size=runner.state_dim)
    try:
        with connect(f"ws://127.0.0.1:{port}") as ws:
            _send(ws, "hello", {"harness_version": "0.8.0", "protocol_version": 1}, 0)
            hello = _recv(ws)
            assert hello["type"] == "hello" and hello["payload"]["protocol_version"] == 1
            assert hello["payload"]["observation_params"] == {"send_state": True, "send_wrist_image": True}
            assert hello["payload"]["thaw"]["replan_steps"] == 2
            _send(ws, "episode_start", {"task": {"name": "pick"}}, 1)
            obs = {"images": {v: _png(im) for v, im in imgs.items()}, "task_description": "pick up the cube",
                   "states": _arr(state)}
            got = []
            for seq in range(2, 5):
                _send(ws, "observation", obs, seq)
                reply = _recv(ws)
                assert reply["type"] == "action" and reply["seq"] == seq
                got.append(reply["payload"]["actions"])
            _send(ws, "episode_start", {"task": {"name": "pick"}}, 8)  # drops the chunk's last action
            _send(ws, "observation", {**obs, "states": None}, 9)  # no state: an error on the same link
            err = _recv(ws)
            assert err["type"] == "error" and err["seq"] == 9 and "state" in err["payload"]["error"]
            _send(ws, "episode_end", {}, 10)
    finally:
        server.stop()
    local = [runner.infer([{"images": {v: resize_with_pad(im, runner.image_size) for v, im in imgs.items()},
                            "state": state.astype(np.float32), "instruction": "pick up the cube",
                            "noise_seed": stable_seed("serve", 0, k)}])[0] for k in range(2)]
    assert all(a.shape == (7,) and a.dtype == np.float32 for a in got)
    # two actions of the first chunk, then the first of a fresh inference
    np.testing.assert_array_equal(np.stack(got), np.stack([local[0][0], local[0][1], local[1][0]]))


def _result(shard=None, partial=False, seed=7):
    eps = [{"episode_id": 0, "metrics": {"success": True}, "steps": 40, "elapsed_sec": 1.5},
           {"episode_id": 1, "metrics": {"success": False}, "failure_reason": "server_error",
            "failure_detail": "Server error: boom"}]
    out = {"benchmark": "libero_spatial", "mode": "sync", "harness_version": "0.8.0", "created_at": "x",
           "config": {"params": {"seed": seed, "suite": "libero_spatial"}}, "seed": seed,
           "metric_keys": {"success": "mean"},
           "tasks": [{"task": f"task {shard or 0}", "episodes": eps, "num_episodes": 2, "num_errors": 1,
                      "avg_steps": 20.0}],
           "server_info": {"thaw": {"checkpoint": "/runs/ck-7/policy", "replan_steps": 5,
                                    "device": {"gpu": "NVIDIA H100", "torch_device": "cuda:0"}}}}
    if shard is not None:
        out["shard"] = {"id": shard, "total": 2}
    if partial:
        out["partial"] = True
    return out


def test_sharded_result_files_are_one_eval_record(tmp_path):
    files = []
    for i in range(2):
        files.append(tmp_path / f"shard{i}.json")
        files[-1].write_text(json.dumps(_result(shard=i)))
    store = tmp_path / "results"
    rec = import_results(files, store)
    assert (rec.benchmark, rec.eval_seed, rec.device_slot, rec.checkpoint_id, rec.replan_every) == \
        ("vla-eval:libero_spatial", 7, "NVIDIA H100", "policy", 5)
    res = load_results(store)
    assert len(res.evals) == 1 and len(res.episodes) == 4 and res.episodes["success"].sum() == 2
    episodes = (store / rec.run_id / "episodes.jsonl").read_text().splitlines()
    assert sum("server_error" in e for e in episodes) == 2  # the failure reason is kept with its row
    with pytest.raises(VlaEvalResultError, match=r"expected 2, got ids \[0\] \(missing \[1\]\)"):
        import_results(files[:1], tmp_path / "other")
    mixed = tmp_path / "seed8.json"
    mixed.write_text(json.dumps(_result(shard=1, seed=8)))
    with pytest.raises(VlaEvalResultError, match="seed 8 differs"):
        import_results([files[0], mixed], tmp_path / "other")


def test_partial_result_is_incomplete_and_bad_files_are_one_line(tmp_path, capsys):
    (tmp_path / "p.json").write_text(json.dumps(_result(partial=True)))
    assert import_results([tmp_path / "p.json"], tmp_path / "results").complete is False
    assert load_results(tmp_path / "results").evals.empty  # left out, as a half-finished evaluation is
    (tmp_path / "bad.json").write_text(json.dumps({"benchmark": "x"}))
    assert thaw(["vla-eval", "import", str(tmp_path / "bad.json"), "--results", str(tmp_path / "r")]) == 2
    assert "not a vla-eval result" in capsys.readouterr().err
