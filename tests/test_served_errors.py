"""A benchmark client against a real `thaw serve` that fails mid-run: an error reply or a killed
server ends that episode as a server error, the evaluation goes on with the next episode (after
reconnecting), and the analysis counts the errors apart. The client is tests/standin_client.py
(the LIBERO client's arguments, plan and run folder; a small world in place of LIBERO's)."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from eval_fixtures import save_tiny_policy

from analysis.load import load_results
from harness import results

TESTS = Path(__file__).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(policy, port) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "serve", str(policy), "--port", str(port),
                             "--device", "cpu"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # up once it accepts connections
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return proc
        except OSError:
            if proc.poll() is not None:
                raise AssertionError(f"thaw serve exited: {proc.stdout.read()}") from None
            time.sleep(0.2)
    proc.kill()
    raise AssertionError("thaw serve did not start in 120 s")


def _client(port, out, env_extra, episodes=4, reconnect_s=120) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
           **env_extra}
    return subprocess.Popen([sys.executable, str(TESTS / "standin_client.py"), "--url", f"ws://127.0.0.1:{port}",
                             "--out", str(out), "--checkpoint-id", "ck", "--suites", "libero_spatial", "--tasks", "0",
                             "--episodes", str(episodes), "--replan", "4", "--steps", "12", "--reconnect-s", str(reconnect_s)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _rows(out):
    (folder,) = [p for p in Path(out).iterdir() if p.is_dir()]
    assert results.read_eval(folder).complete
    return results.read_episodes(folder)


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policy")
    save_tiny_policy(folder, preset="libero-tiny")
    return folder


# starts and kills a real server (about 15 s): in .ci/run's slow group
@pytest.mark.slow
def test_an_error_reply_and_a_killed_server_end_one_episode_each_and_the_run_goes_on(policy, tmp_path):
    port = _free_port()
    server = _serve(policy, port)
    try:
        # episode 1 sends an observation the server refuses: an error reply, mid-run
        client = _client(port, tmp_path / "reply", {"THAW_STANDIN_BAD_EPISODES": "1"})
        out, err = client.communicate(timeout=300)
        assert client.returncode == 0, err
        reply = _rows(tmp_path / "reply")
        assert [results.end_reason(r) for r in reply][1] == "server_error" and not reply[1]["success"]
        assert "server replied with an error" in reply[1]["end_detail"] and "state" in reply[1]["end_detail"]
        assert all(results.end_reason(r) in results.OUTCOME_REASONS for i, r in enumerate(reply) if i != 1)

        # the server SIGKILLed while episode 1 runs, then started again: that episode is a server
        # error, the client connects again and runs the rest
        client = _client(port, tmp_path / "killed", {"THAW_STANDIN_STEP_S": "0.1"})
        first = client.stdout.readline()
        assert "episode 0" in first, first + client.stderr.read()
        os.kill(server.pid, signal.SIGKILL)
        server.wait()
        server = _serve(policy, port)
        out, err = client.communicate(timeout=300)
        assert client.returncode == 0, err
    finally:
        server.kill()
        server.wait()
    killed = _rows(tmp_path / "killed")
    assert len(killed) == 4 and [results.end_reason(r) for r in killed].count("server_error") == 1
    lost = next(r for r in killed if results.end_reason(r) == "server_error")
    assert lost["episode"] == 1 and "server lost" in lost["end_detail"] and lost["steps"] < 12
    # the episodes that ran are the ones a clean server gives (the same scenes and noise seeds)
    clean = {r["episode"]: r["actions_sha"] for r in reply if results.end_reason(r) != "server_error"}
    assert {r["episode"]: r["actions_sha"] for r in killed if results.end_reason(r) != "server_error"} == {
        e: sha for e, sha in clean.items() if e != 1}
    res = load_results(tmp_path / "killed")
    assert len(res.errors) == 1 and "(server_error 1)" in res.notes[0] and len(res.episodes) == 3


@pytest.mark.slow
def test_a_server_that_stays_gone_stops_the_run_in_one_line_and_a_rerun_resumes(policy, tmp_path):
    port = _free_port()
    server = _serve(policy, port)
    try:
        client = _client(port, tmp_path, {"THAW_STANDIN_STEP_S": "0.1"}, episodes=3, reconnect_s=2)
        assert "episode 0" in client.stdout.readline()
        os.kill(server.pid, signal.SIGKILL)
        server.wait()
        out, err = client.communicate(timeout=120)
    finally:
        server.kill()
        server.wait()
    assert client.returncode == 2 and len(err.strip().splitlines()) == 1, err
    assert f"policy server ws://127.0.0.1:{port} is gone" in err and "re-run the same command to resume" in err
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert not results.read_eval(folder).complete
    assert [results.end_reason(r) for r in results.read_episodes(folder)][1:] == ["server_error"]  # the episode it cut
    server = _serve(policy, port)
    try:
        again = _client(port, tmp_path, {}, episodes=3)
        out, err = again.communicate(timeout=300)
    finally:
        server.kill()
        server.wait()
    assert again.returncode == 0, err
    rows = _rows(tmp_path)
    assert [r["episode"] for r in rows] == [0, 1, 2] and results.end_reason(rows[1]) == "server_error"
    assert out.count(" episode ") == 1  # only episode 2 ran again
