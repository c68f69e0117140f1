"""openpi's own client against `thaw serve`: openpi-client 0.1.2 in its own environment.

An untrained LIBERO-interface policy as `thaw init` writes it is served by the real `thaw serve`;
openpi's WebsocketClientPolicy + ActionChunkBroker, with the observation keys of openpi's LIBERO
example client, receive numpy action chunks equal to the harness client's for the same noise
seed, see a bad observation as openpi's RuntimeError, and leave without a close frame as openpi
does, which the server logs in one line, with no traceback."""

import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest
from compat_envs import compat_python, run_script

from harness.cli import main as thaw
from harness.eval.client import PolicyClient

pytestmark = pytest.mark.compat


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_healthy(port: int, proc, timeout=120) -> None:
    end = time.time() + timeout
    while time.time() < end:
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    raise AssertionError("thaw serve did not become healthy")


def test_openpi_client_and_broker_get_the_harness_clients_actions(tmp_path):
    python = compat_python("openpi")
    assert thaw(["init", "--preset", "libero-tiny", "--out", str(tmp_path / "policy"), "align.weight=0"]) == 0
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "serve", str(tmp_path / "policy"), "--port",
                             str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_healthy(port, proc)
        out = run_script(python, "openpi_client_run.py", str(port), "64", "8")
        assert out["meta"] == {"chunk": 8, "action_dim": 7, "views": ["agentview", "wrist"], "image_size": 64}
        assert out["dtype"] == "float32"
        chunk = np.asarray(out["chunk"], np.float32)
        assert chunk.shape == (8, 7)
        obs = out["obs"]
        with PolicyClient(f"ws://127.0.0.1:{port}") as client:
            reply = client.infer({"images": {v: np.asarray(img, np.uint8) for v, img in obs["images"].items()},
                                  "state": np.asarray(obs["state"], np.float32), "instruction": obs["instruction"]},
                                 noise_seed=out["noise_seed"])
        np.testing.assert_array_equal(reply["actions"], chunk)
        assert out["error"].startswith("Error in inference server:") and "observation lacks wrist, state" in out["error"]
    finally:
        proc.terminate()
        log = proc.communicate(timeout=60)[0]
    assert "left without a close frame" in log and "Traceback" not in log, log


@pytest.mark.parametrize("resize", [True, False])
def test_openpis_libero_example_loop_at_its_defaults(tmp_path, resize):
    """openpi's LIBERO example at its defaults (224-pixel images, replan every 5) against a 64-pixel
    policy with an 8-action chunk: every call answered (resized as openpi's policies resize), each
    episode runs to its step limit; with --no-resize the example's caught error names the size."""
    python = compat_python("openpi")
    assert thaw(["init", "--preset", "libero-tiny", "--out", str(tmp_path / "policy"), "align.weight=0"]) == 0
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "serve", str(tmp_path / "policy"), "--port",
                             str(port), *([] if resize else ["--no-resize"])],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_healthy(port, proc)
        out = run_script(python, "openpi_libero_loop.py", str(port), "2")
    finally:
        proc.terminate()
        log = proc.communicate(timeout=60)[0]
    assert out["markers"] == [{"type": "episode_start", "ok": True}] * 2
    assert out["meta"] == {"chunk": 8, "image_size": 64, "replan_steps_max": 8,
                           "image_resize": "resize_with_pad" if resize else None}
    if resize:
        assert out["caught"] == [] and out["steps"] == [230, 230] and out["calls"] == 2 * 44, out
    else:
        assert len(out["caught"]) == 2 and out["calls"] == 0
        assert "224x224, the policy takes 64x64" in out["caught"][0] and "--args.resize-size 64" in out["caught"][0]
    assert "Traceback" not in log, log
