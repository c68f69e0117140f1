"""wandb after a kill and resume holds every step exactly once, read back by wandb's own reader.

A tiny run mirrored offline is SIGKILLed (with its wandb service) at a random step past its first
checkpoint and resumed. The run's offline folders, read with `wandb leet history` (what `wandb
sync --id` would upload, in start order), hold each of the 24 steps once, with metrics.jsonl's values.
"""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("wandb")

WORKER = Path(__file__).with_name("train_worker.py")
ARGS = ["align.weight=0", "train.steps=24", "train.checkpoint_every=4", "train.log_every=1", "train.batch_size=4",
        "train.per_device_batch=4", "track.wandb=offline"]


def _worker(run_dir):
    env = {**os.environ, "WANDB_SILENT": "true"}
    env.pop("WANDB_MODE", None)
    return subprocess.Popen([sys.executable, str(WORKER), str(run_dir), *ARGS], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _history(folder: Path, key: str) -> list[dict]:
    rows, cursor = [], None
    while True:
        cmd = [sys.executable, "-m", "wandb", "leet", "history", str(folder), "--keys", key, "--limit", "1000"]
        out = subprocess.run([*cmd, *(["--after", cursor] if cursor else [])], capture_output=True, text=True,
                             timeout=120)
        if out.returncode != 0 and not rows:
            return None  # a record wandb cannot read (killed before it wrote one): a sync uploads nothing of it
        assert out.returncode == 0, out.stderr[-2000:]
        page = json.loads(out.stdout)
        rows += page["rows"]
        cursor = page.get("next_cursor") if page.get("has_more") else None
        if not cursor:
            return rows


@pytest.mark.slow  # about 20 s: .ci/run runs it in its slow group
def test_killed_and_resumed_offline_run_holds_every_step_once(tmp_path):
    run = tmp_path / "run"
    proc = _worker(run)
    kill_after = random.Random().randint(6, 18)  # past the first checkpoint (step 4)
    metrics = run / "metrics.jsonl"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= kill_after:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its wandb service
    proc.wait()
    assert not (run / "done.json").exists(), "the run finished before it could be killed"
    resumed = _worker(run)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err[-2000:]
    run_id = (run / "wandb_id.txt").read_text().strip()
    folders = sorted((run / "wandb").glob(f"offline-run-*-{run_id}"))
    assert len(folders) == 2
    histories = [_history(f, "loss") for f in folders]
    # the resumed run's wandb service may still be writing its record after the trainer exits (it runs
    # in its own process): its folder is read again until it is whole, for at most a minute
    deadline = time.time() + 60
    while histories[-1] is None and time.time() < deadline:
        time.sleep(1)
        histories[-1] = _history(folders[-1], "loss")
    assert histories[-1] is not None  # the resumed process's record is whole
    steps = [r["_step"] for h in histories if h for r in h]
    assert sorted(steps) == list(range(24)), steps  # none twice, none missing
    assert f"wandb run {run_id} resumed (offline)" in err and f"wandb sync --id {run_id}" in err, err
    logged = {r["step"]: r["loss"] for r in map(json.loads, metrics.read_text().splitlines()) if "loss" in r}
    for h in histories:
        for r in h or []:
            assert r["loss"] == pytest.approx(logged[r["_step"]], rel=1e-6)
