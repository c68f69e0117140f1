"""train.strategy=fsdp (FSDP2) on 2 gloo processes: the steps of one process with 2x accumulation,
a kill-and-resume that ends there, and checkpoints that export to the same policy."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from helpers import SyntheticDataset
from safetensors.torch import load_file

from harness.config import load_config
from harness.errors import ConfigError

WORKER = Path(__file__).with_name("train_worker.py")
# lr pinned below the tiny preset's (the miniature's 1e-3): the final weights are compared to float
# tolerance, and at 1e-3 the last-bit differences between FSDP's and one process's steps grew past it
# within the 8 steps (a cross-attention bias), while the losses still agreed to 1e-5
RUN = ["train.steps=8", "train.lr=3e-4", "train.checkpoint_every=2", "train.log_every=1", "train.batch_size=8",
       "train.per_device_batch=4", "track.wandb=disabled", "align.weight=0.5", "align.teacher=wm-tiny",
       "align.teacher_dim=null"]


def _worker(run_dir, overrides, env=None):
    return subprocess.Popen([sys.executable, str(WORKER), str(run_dir), *overrides],
                            env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _two_ranks(run_dir, overrides):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = str(s.getsockname()[1])
    return [_worker(run_dir, overrides, {"RANK": str(r), "LOCAL_RANK": str(r), "WORLD_SIZE": "2",
                                         "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port}) for r in range(2)]


def _wait(procs):
    codes = [p.wait(timeout=240) for p in procs]
    assert codes == [0] * len(procs), [p.stderr.read().decode()[-3000:] for p in procs]


def _losses(run_dir):
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r["loss"] for r in rows if "loss" in r]


def _cache(tmp_path, overrides):
    from harness.cache import write_cache

    data = SyntheticDataset(load_config("tiny", overrides=overrides), n=24)  # what train_worker trains on
    keys = [[s["trajectory_id"], s["base_index"]] for s in data.samples]
    feats = torch.randn(len(keys), 2, 24, generator=torch.Generator().manual_seed(3)).numpy()
    write_cache(tmp_path / "cache", keys, feats, {"teacher": "wm-tiny", "views": ["agentview", "wrist"],
                                                  "layer": "final", "dataset_version": data.fingerprint})


def test_strategy_is_validated():
    with pytest.raises(ConfigError, match="train.strategy must be one of 'ddp', 'fsdp', got 'zero3'"):
        load_config("tiny", overrides=["train.strategy=zero3"])
    assert load_config("paper-qwen3vl-4b").train.strategy == "fsdp"


@pytest.mark.slow  # 2 gloo processes, over 15 s: run by .ci/run's slow step
def test_fsdp_two_ranks_killed_and_resumed_equal_one_process_with_accumulation(tmp_path):
    overrides = [*RUN, f"align.cache={tmp_path / 'cache'}"]
    _cache(tmp_path, overrides)
    single = tmp_path / "single"
    _wait([_worker(single, overrides)])  # accumulation 2

    sharded = tmp_path / "fsdp"
    fsdp = [*overrides, "train.strategy=fsdp"]
    procs = _two_ranks(sharded, fsdp)
    deadline = time.time() + 180
    while time.time() < deadline and all(p.poll() is None for p in procs):
        if (sharded / "metrics.jsonl").is_file() and len(_losses(sharded)) >= 3:  # past the step-2 checkpoint
            break
        time.sleep(0.01)
    for p in procs:
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert not (sharded / "done.json").exists(), "the run finished before it could be killed"
    _wait(_two_ranks(sharded, fsdp))

    torch.testing.assert_close(_losses(sharded), _losses(single), rtol=1e-5, atol=1e-6)
    summary = json.loads((sharded / "done.json").read_text())
    assert [r["resumed_from"] > 0 for r in summary["ranks"]] == [True, True]  # resumed, not restarted
    full = sum(t.numel() * 4 for t in load_file(str(Path(summary["final_checkpoint"]) / "model.safetensors")).values())
    assert all(r["param_bytes"] < 0.6 * full for r in summary["ranks"])  # each rank held about half
    meta = json.loads((Path(summary["final_checkpoint"]).parent / "trainer.json").read_text())
    assert (meta["strategy"], meta["world_size"], meta["accumulation"]) == ("fsdp", 2, 1)

    # the gathered checkpoint is the single-process one, to float tolerance, and exports the same way
    from harness.models.export import export_policy

    ref = json.loads((single / "done.json").read_text())["final_checkpoint"]
    a = load_file(str(export_policy(ref, tmp_path / "export-single") / "model.safetensors"))
    b = load_file(str(export_policy(summary["final_checkpoint"], tmp_path / "export-fsdp") / "model.safetensors"))
    assert list(a) == list(b) and not any(k.startswith("projector.") for k in b)
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5, msg=k)


@pytest.mark.slow  # 2 gloo processes, over 15 s: run by .ci/run's slow step
def test_a_ddp_run_resumes_under_fsdp(tmp_path):
    """train.strategy is result-neutral: a run killed on 2 DDP ranks resumes on 2 FSDP ranks and
    ends where an uninterrupted one-process run ends; held-out validation samples through the
    sharded policy."""
    overrides = [*RUN, "align.weight=0", "train.val_fraction=0.25", "train.val_every=4", "train.val_samples=4"]
    full = tmp_path / "full"
    _wait([_worker(full, overrides)])
    run = tmp_path / "run"
    procs = _two_ranks(run, overrides)
    deadline = time.time() + 180
    while time.time() < deadline and all(p.poll() is None for p in procs):
        if (run / "metrics.jsonl").is_file() and len(_losses(run)) >= 3:
            break
        time.sleep(0.01)
    for p in procs:
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert not (run / "done.json").exists(), "the run finished before it could be killed"
    _wait(_two_ranks(run, [*overrides, "train.strategy=fsdp"]))
    summary = json.loads((run / "done.json").read_text())
    assert all(r["resumed_from"] > 0 for r in summary["ranks"])
    torch.testing.assert_close(_losses(run), _losses(full), rtol=1e-5, atol=1e-6)
    assert summary["val_action_mse"] == pytest.approx(json.loads((full / "done.json").read_text())["val_action_mse"],
                                                      rel=1e-4)


@pytest.mark.slow  # 2 gloo processes, over 15 s: run by .ci/run's slow step
def test_fsdp_shards_the_gr00t_head_block_by_block_and_matches_one_process(tmp_path):
    """model.head.kind=gr00t_n15 (an imported StarVLA policy fine-tuned further): its DiT blocks are
    sharded one by one like the thaw head's, and 2 FSDP ranks take the steps of one process with 2x
    accumulation (dropout off, so the two runs draw the same)."""
    from harness.models.gr00t_head import _Block
    from harness.models.policy import QwenGR00T
    from harness.train.fsdp import block_modules

    overrides = [*RUN, "train.steps=3", "align.weight=0", "model.head.kind=gr00t_n15", "model.head.gr00t.dropout=0"]
    cfg = load_config("tiny", overrides=overrides)
    policy = QwenGR00T.build(cfg.model, cfg.align)
    assert sum(isinstance(m, _Block) for m in block_modules(policy)) == cfg.model.head.layers
    single = tmp_path / "single"
    _wait([_worker(single, overrides)])
    sharded = tmp_path / "fsdp"
    _wait(_two_ranks(sharded, [*overrides, "train.strategy=fsdp"]))
    torch.testing.assert_close(_losses(sharded), _losses(single), rtol=1e-5, atol=1e-6)
    summary = json.loads((sharded / "done.json").read_text())
    full = sum(t.numel() * 4 for t in load_file(str(Path(summary["final_checkpoint"]) / "model.safetensors")).values())
    assert all(r["param_bytes"] < 0.6 * full for r in summary["ranks"])
