import json
import os
import random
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
from harness.models.policy import QwenGR00T
from harness.train import TrainingDiverged, train
from harness.train.sampler import StepSampler
from harness.train.schedule import lr_factor

WORKER = Path(__file__).with_name("train_worker.py")
BASE = ["align.weight=0", "train.steps=24", "train.checkpoint_every=4", "train.log_every=1",
        "train.batch_size=4", "train.per_device_batch=4", "track.wandb=disabled"]


def tiny_cfg(*extra):
    return load_config("tiny", overrides=[*BASE, *extra])


def final_weights(run_dir: Path) -> dict[str, torch.Tensor]:
    summary = json.loads((run_dir / "done.json").read_text())
    return load_file(str(Path(summary["final_checkpoint"]) / "model.safetensors"))


def assert_same_weights(a, b, exact=True):
    assert list(a) == list(b)
    for k in a:
        if exact:
            assert torch.equal(a[k], b[k]), k
        else:
            torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)


def test_cosine_schedule_reaches_minimum_at_last_step():
    steps, warmup, floor = 50, 5, 0.1
    f = [lr_factor(s, steps, warmup, floor) for s in range(steps)]
    assert f[:warmup] == sorted(f[:warmup]) and f[warmup - 1] == 1.0
    assert f[warmup:] == sorted(f[warmup:], reverse=True)
    assert f[-1] == pytest.approx(floor, abs=1e-12)


def test_training_logs_schedule_and_skips_when_done(tmp_path):
    cfg = tiny_cfg("train.steps=12", "train.warmup_steps=2", "train.min_lr_ratio=0.2", "train.lr=1e-3")
    train(cfg, tmp_path, SyntheticDataset(cfg), progress=False)
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(12))
    assert rows[-1]["lr/head"] == pytest.approx(2e-4) and rows[1]["lr/head"] == pytest.approx(1e-3)
    assert (tmp_path / "config.yaml").is_file()
    stamp = (tmp_path / "metrics.jsonl").stat().st_mtime_ns
    train(cfg, tmp_path, SyntheticDataset(cfg), progress=False)  # finished: nothing happens
    assert (tmp_path / "metrics.jsonl").stat().st_mtime_ns == stamp


def test_keeps_last_k_checkpoints(tmp_path):
    cfg = tiny_cfg("train.steps=12", "train.keep_last=2")
    train(cfg, tmp_path, SyntheticDataset(cfg), progress=False)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step_00000008", "step_00000012"]


def _run_worker(run_dir, *overrides, env=None):
    return subprocess.Popen([sys.executable, str(WORKER), str(run_dir), *BASE, *overrides],
                            env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


@pytest.mark.slow  # 15-25 s: run by .ci/run's slow group, outside the default suite's budget
def test_sigkill_and_resume_is_bit_identical(tmp_path):
    full = tmp_path / "full"
    assert _run_worker(full).wait(timeout=300) == 0
    killed = tmp_path / "killed"
    proc = _run_worker(killed)
    # any step past the first checkpoint, from a seed printed so a failing kill point can be replayed
    seed = int(os.environ.get("THAW_KILL_SEED", random.SystemRandom().randrange(10**6)))
    kill_after = random.Random(seed).randint(5, 18)
    print(f"killing after step {kill_after} (THAW_KILL_SEED={seed})")
    deadline = time.time() + 240
    metrics = killed / "metrics.jsonl"
    while time.time() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= kill_after:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "done.json").exists(), "the run finished before it could be killed"
    assert _run_worker(killed).wait(timeout=300) == 0
    assert_same_weights(final_weights(full), final_weights(killed), exact=True)
    steps = [json.loads(x)["step"] for x in metrics.read_text().splitlines()]
    assert steps == list(range(24))  # no step logged twice, none missing


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_gloo_equals_one_process_with_accumulation(tmp_path):
    common = ["train.steps=6", "train.checkpoint_every=6", "train.batch_size=8", "train.per_device_batch=4"]
    single = tmp_path / "single"
    assert _run_worker(single, *common).wait(timeout=300) == 0  # accumulation 2
    ddp = tmp_path / "ddp"
    port = str(_free_port())
    procs = [_run_worker(ddp, *common, env={"RANK": str(r), "LOCAL_RANK": str(r), "WORLD_SIZE": "2",
                                            "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port}) for r in range(2)]
    codes = [p.wait(timeout=300) for p in procs]
    assert codes == [0, 0], [p.stderr.read().decode()[-2000:] for p in procs]
    meta = json.loads(next((ddp / "checkpoints").iterdir()).joinpath("trainer.json").read_text())
    assert (meta["world_size"], meta["accumulation"]) == (2, 1)
    assert_same_weights(final_weights(single), final_weights(ddp), exact=False)


def test_nonfinite_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    cfg = tiny_cfg("train.steps=20", "train.checkpoint_every=2")
    data = SyntheticDataset(cfg, n=16)
    bad = StepSampler(16, 4, cfg.train.seed).index(13)  # first seen at step 3, after a checkpoint
    data.samples[bad]["actions"] = data.samples[bad]["actions"].clone()
    data.samples[bad]["actions"][0, 0] = float("nan")  # one bad demonstration frame
    with pytest.raises(TrainingDiverged, match=r"non-finite at step 3 .*last good checkpoint: .*step_00000002"):
        train(cfg, tmp_path, data, progress=False)
    kept = sorted((tmp_path / "checkpoints").iterdir())
    assert kept and not (tmp_path / "done.json").exists()
    for k in kept:
        assert all(torch.isfinite(v).all() for v in load_file(str(k / "policy" / "model.safetensors")).values())


def test_resume_with_changed_config_is_refused(tmp_path):
    cfg = tiny_cfg("train.steps=4", "train.checkpoint_every=2")
    data = SyntheticDataset(cfg)
    (tmp_path / "config.yaml").parent.mkdir(exist_ok=True)
    train(cfg, tmp_path, data, progress=False)
    (tmp_path / "done.json").unlink()
    with pytest.raises(ConfigError, match=r"cannot be resumed with train.lr=0.001, but this run asks for train.lr=0.5"):
        train(tiny_cfg("train.steps=4", "train.checkpoint_every=2", "train.lr=0.5"), tmp_path, data, progress=False)


def test_wandb_offline_run_holds_config_and_metrics(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = load_config("tiny", overrides=[*BASE[:-1], "train.steps=3", "track.wandb=offline", "track.group=cell-x"])
    train(cfg, tmp_path, SyntheticDataset(cfg), progress=False)
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1
    run_id = (tmp_path / "wandb_id.txt").read_text().strip()
    assert runs[0].name.endswith(run_id)
    (record,) = runs[0].glob("*.wandb")  # the offline record that `wandb sync` uploads
    data = record.read_bytes()
    assert b"per_device_batch" in data and b"cell-x" in data  # config and group
    assert b"action_loss" in data and b"grad_norm" in data  # metrics


def test_wandb_disabled_env_still_trains(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "disabled")
    cfg = load_config("tiny", overrides=[*BASE[:-1], "train.steps=2", "track.wandb=offline"])
    train(cfg, tmp_path, SyntheticDataset(cfg), progress=False)
    assert (tmp_path / "done.json").is_file() and not (tmp_path / "wandb").exists()


def _cache_for(data, path, dim=32, views=("agentview", "wrist"), teacher="wm-tiny"):
    from harness.cache import write_cache

    keys = [[s["trajectory_id"], s["base_index"]] for s in data.samples]
    feats = torch.randn(len(keys), len(views), dim, generator=torch.Generator().manual_seed(9)).numpy()
    return write_cache(path, keys, feats, {"teacher": teacher, "views": list(views), "layer": "final",
                                            "dataset_version": data.fingerprint})


def test_distilled_run_reads_teacher_rows_by_key(tmp_path):
    cfg = tiny_cfg("train.steps=6", "align.weight=0.5", "align.teacher_dim=null", "align.teacher=wm-tiny",
                   f"align.cache={tmp_path / 'cache'}")
    data = SyntheticDataset(cfg)
    _cache_for(data, tmp_path / "cache", dim=24)
    train(cfg, tmp_path / "run", data, progress=False)
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all(0 <= r["align_loss"] <= 2 for r in rows)
    assert rows[0]["loss"] == pytest.approx(rows[0]["action_loss"] + 0.5 * rows[0]["align_loss"], rel=1e-5)
    ckpt_policy = Path(json.loads((tmp_path / "run" / "done.json").read_text())["final_checkpoint"])
    state = load_file(str(ckpt_policy / "model.safetensors"))
    assert state["projector.net.2.weight"].shape[0] == 24  # D_t sized from the cache


def test_cache_for_another_teacher_is_refused(tmp_path):
    from harness.errors import ThawError

    cfg = tiny_cfg("align.weight=0.5", "align.teacher=cosmos3-nano", f"align.cache={tmp_path / 'cache'}")
    data = SyntheticDataset(cfg)
    _cache_for(data, tmp_path / "cache", teacher="wm-tiny")
    with pytest.raises(ThawError, match="built with teacher='wm-tiny', but this run asks for teacher='cosmos3-nano'"):
        train(cfg, tmp_path / "run", data, progress=False)


def test_a_bit_flipped_cache_is_refused_before_training(tmp_path):
    from harness.errors import ThawError

    cfg = tiny_cfg("align.weight=0.5", "align.teacher=wm-tiny", f"align.cache={tmp_path / 'cache'}")
    data = SyntheticDataset(cfg)
    _cache_for(data, tmp_path / "cache")
    features = tmp_path / "cache" / "features.bin"
    raw = bytearray(features.read_bytes())
    raw[len(raw) // 2] ^= 0x10  # same size, one bit different
    features.write_bytes(bytes(raw))
    with pytest.raises(ThawError, match=r"features\.bin does not match its checksum"):
        train(cfg, tmp_path / "run", data, progress=False)
    assert not (tmp_path / "run" / "config.yaml").exists()


def test_cache_of_another_dataset_is_refused(tmp_path):
    from harness.errors import ThawError

    cfg = tiny_cfg("align.weight=0.5", "align.teacher=wm-tiny", f"align.cache={tmp_path / 'cache'}")
    _cache_for(SyntheticDataset(cfg, seed=1), tmp_path / "cache")  # same keys, another dataset's content
    with pytest.raises(ThawError, match="built with dataset_version='synthetic-.*seed1.*but this run asks for "
                                        "dataset_version='synthetic-.*seed0"):
        train(cfg, tmp_path / "run", SyntheticDataset(cfg, seed=0), progress=False)


def test_finished_run_rerun_with_a_result_changing_key_is_refused(tmp_path):
    from harness.errors import ConfigError

    cfg = tiny_cfg("train.steps=2", "align.weight=0")
    data = SyntheticDataset(cfg)
    first = train(cfg, tmp_path, data, progress=False)
    # the same run again, or with only result-neutral keys changed, is the finished run
    same = tiny_cfg("train.steps=2", "align.weight=0", "data.num_workers=1", "name=renamed")
    assert train(same, tmp_path, data, progress=False) == first
    other = tiny_cfg("train.steps=2", "align.weight=0.5", "align.teacher_dim=32")
    with pytest.raises(ConfigError, match=r"is finished with align.weight=0.0, but this run asks for align.weight=0.5"):
        train(other, tmp_path, data, progress=False)


def test_baseline_step_time_ratio_is_printed_by_a_benchmark():
    """The benchmark exists and reports a ratio (its figures are for people, not asserted)."""
    from harness.train.timing import step_time

    cfg = tiny_cfg()
    rows = step_time(cfg, SyntheticDataset(cfg), steps=2, warmup=1, online_teacher=False)
    assert {r["variant"] for r in rows} == {"baseline", "distilled (cache)"}
    assert all(r["median_ms"] > 0 for r in rows)


def test_validation_holds_out_trajectories_and_can_stop_a_run(tmp_path):
    from harness.train.validation import split

    cfg = tiny_cfg("train.steps=12", "train.val_fraction=0.25", "train.val_every=3", "train.val_samples=6")
    data = SyntheticDataset(cfg, n=32, episode_len=4)  # 8 trajectories, 2 held out
    train_idx, val_idx = split(data, 0.25, cfg.train.seed)
    traj = lambda idx: {data.samples[i]["trajectory_id"] for i in idx}  # noqa: E731
    assert len(traj(val_idx)) == 2 and not traj(val_idx) & traj(train_idx)
    seen = []
    summary = train(cfg, tmp_path, data, progress=False,
                    on_validation=lambda step, v: seen.append((step, v)) or step >= 6)
    assert [s for s, _ in seen] == [3, 6] and all(v > 0 for _, v in seen)
    assert summary["stopped_early"] and summary["steps"] == 6 and summary["planned_steps"] == 12
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert max(r["step"] for r in rows) == 5  # nothing trained past the stop
    assert [r["val_action_mse"] for r in rows if "val_action_mse" in r] == [v for _, v in seen]


def test_thaw_train_on_a_finished_run_with_another_lambda_exits_2_naming_the_key(tmp_path, capsys):
    from lerobot_fixtures import make_episodes, write_v2

    from harness.cli import main as thaw

    write_v2(tmp_path / "ds", make_episodes(lengths=(6, 9), size=32), starvla=True)
    args = ["train", "--preset", "libero-tiny", "--run-dir", str(tmp_path / "run"), f"data.dataset={tmp_path / 'ds'}",
            "align.weight=0", "train.steps=2", "train.batch_size=4", "train.per_device_batch=4", "track.wandb=disabled"]
    assert thaw(args) == 0
    capsys.readouterr()
    assert thaw([*args, "align.weight=0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "align.weight=0.0, but this run asks for align.weight=0.5" in err and len(err.splitlines()) == 1


def test_bf16_precision_keeps_fp32_master_weights_so_small_updates_land(tmp_path):
    """The paper's precision settings (bf16 backbone, train.precision=bf16) at the schedule's final lr:
    every backbone weight that receives a gradient changes over 2 steps (pure bf16 AdamW rounds most
    such updates away); the saved policy records bf16 as its deployment dtype and loads back in it."""
    cfg = tiny_cfg("train.steps=2", "train.lr=5e-6", "train.warmup_steps=0", "train.min_lr_ratio=1.0",
                   "train.checkpoint_every=2", "model.backbone.dtype=bfloat16", "train.precision=bf16")
    data = SyntheticDataset(cfg)
    torch.manual_seed(cfg.train.seed)
    start = QwenGR00T.build(cfg.model, cfg.align, dtype="float32")
    from harness.batch import collate

    start(collate([data[i] for i in range(4)]))["loss"].backward()
    graded = {f"backbone.{n}" for n, p in start.backbone.named_parameters() if p.grad is not None and p.grad.abs().max() > 0}
    before = {k: v.detach().clone() for k, v in start.state_dict().items()}
    train(cfg, tmp_path, data, progress=False)
    after = final_weights(tmp_path)
    assert graded and all(after[k].dtype == torch.float32 for k in graded)  # masters are kept
    unchanged = [k for k in graded if torch.equal(after[k], before[k])]
    assert unchanged == []
    ckpt = Path(json.loads((tmp_path / "done.json").read_text())["final_checkpoint"])
    deployed = QwenGR00T.from_pretrained(ckpt)
    assert next(deployed.backbone.parameters()).dtype == torch.bfloat16



def test_activation_checkpointing_keeps_fewer_activations_and_the_same_gradients():
    """model.backbone.gradient_checkpointing: the decoder layers' activations are not kept for
    backward (recomputed there instead), and the gradients are those of the run that kept them."""
    from harness.batch import collate

    grads, saved = {}, {}
    for on in (False, True):
        cfg = tiny_cfg(f"model.backbone.gradient_checkpointing={str(on).lower()}", "align.weight=0.5")
        data = SyntheticDataset(cfg)
        torch.manual_seed(0)
        policy = QwenGR00T.build(cfg.model, cfg.align).train()
        batch = collate([data[i] for i in range(4)])
        batch["teacher_features"] = torch.randn(4, 2, 32, generator=torch.Generator().manual_seed(1))
        batch["flow_noise"] = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(2))
        batch["flow_tau"] = torch.rand(4, generator=torch.Generator().manual_seed(3))
        weights = {p.data_ptr() for p in policy.parameters()}
        saved[on] = 0

        def pack(t, on=on, weights=weights):  # what autograd keeps for backward (weights aside)
            if t.data_ptr() not in weights:
                saved[on] += t.numel() * t.element_size()
            return t

        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            loss = policy(batch)["loss"]
        loss.backward()
        grads[on] = {n: p.grad for n, p in policy.named_parameters() if p.grad is not None}
    assert saved[True] < 0.7 * saved[False], saved
    assert list(grads[True]) == list(grads[False]) and any(n.startswith("backbone.") for n in grads[True])
    for n, g in grads[False].items():
        torch.testing.assert_close(grads[True][n], g, rtol=1e-5, atol=1e-7, msg=n)
