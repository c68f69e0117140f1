"""vla-eval's own client code against `thaw serve --protocol vla-eval`: vla-eval 0.8.0 in its own
environment. Its Connection (hello, episode start/end, PNG-coded images), its synchronous episode
runner and its result collector evaluate an untrained LIBERO-interface policy on a stand-in LIBERO
benchmark; the result file it writes is imported into the results store and read by analysis."""

import json
import subprocess
import sys

import pytest
from compat_envs import compat_python, run_script
from test_compat_openpi import _free_port, _wait_healthy

from harness.cli import main as thaw

pytestmark = pytest.mark.compat


def test_vla_eval_runner_scores_a_served_policy_and_analysis_reads_its_result(tmp_path):
    python = compat_python("vla-eval")
    assert thaw(["init", "--preset", "libero-tiny", "--out", str(tmp_path / "policy"), "align.weight=0"]) == 0
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "serve", str(tmp_path / "policy"), "--port",
                             str(port), "--protocol", "vla-eval", "--replan-steps", "4"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out_json = tmp_path / "standin_libero.json"
    try:
        _wait_healthy(port, proc)
        out = run_script(python, "vla_eval_run.py", str(port), str(out_json))
    finally:
        proc.terminate()
        log = proc.communicate(timeout=60)[0]
    assert out["hello"] == {"protocol_version": 1, "model_server": "thaw",
                            "observation_params": {"send_state": True, "send_wrist_image": True}}
    assert out["shapes"] == [[7]] and out["n_actions"] == 30  # 3 episodes x 10 steps, one action each
    assert "observation_failed" in out["error"] and "state" in out["error"]
    assert "Traceback" not in log, log

    result = json.loads(out_json.read_text())
    assert result["mean_success"] == 0.75 and result["tasks"][1]["num_errors"] == 1
    store = tmp_path / "results"
    assert thaw(["vla-eval", "import", str(out_json), "--results", str(store)]) == 0
    from analysis.load import load_results

    res = load_results(store)
    (ev,) = res.evals.to_dict("records")
    assert ev["benchmark"] == "vla-eval:standin_libero" and ev["eval_seed"] == 3 and ev["checkpoint_id"] == "policy"
    assert ev["device.torch_device"] == "cpu"
    eps = res.episodes.sort_values(["task", "episode"])
    assert len(eps) == 4 and eps["success"].sum() == 3 and set(eps["suite"]) == {"standin"}
    assert list(eps["steps"]) == [10, 0, 10, 10]  # "open the drawer" ep 1 failed at the server
