"""A run checkpointed on N ranks resumes on M ranks (2 gloo processes -> 1 and 1 -> 2): the same
global batch and sample order, so it ends where an uninterrupted one-process run ends."""

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file
from test_train_fsdp import _losses, _two_ranks, _wait, _worker

from harness.config import load_config
from harness.errors import ConfigError
from harness.io import atomic_write_json
from harness.train.loop import _resumable_accumulation

RUN = ["train.steps=8", "train.checkpoint_every=2", "train.keep_last=8", "train.log_every=1", "train.batch_size=8",
       "train.per_device_batch=4", "track.wandb=disabled", "align.weight=0"]


def _as_killed_after(run_dir, step, copy_to):
    """The folder a kill right after step `step`'s checkpoint leaves: no done.json, nothing later."""
    shutil.copytree(run_dir, copy_to)
    (copy_to / "done.json").unlink()
    for folder in (copy_to / "checkpoints").iterdir():
        if int(folder.name.removeprefix("step_")) > step:
            shutil.rmtree(folder)
    return copy_to


def _resumed(procs):
    errs = [p.communicate(timeout=240)[1].decode() for p in procs]
    assert [p.returncode for p in procs] == [0] * len(procs), [e[-3000:] for e in errs]
    return errs


def _final_weights(run_dir):
    summary = json.loads((run_dir / "done.json").read_text())
    return summary, load_file(f"{summary['final_checkpoint']}/model.safetensors")


@pytest.mark.slow  # 2 gloo processes, about 30 s: run by .ci/run's slow step
def test_resume_on_another_world_size_ends_where_one_process_ends(tmp_path):
    single, two = tmp_path / "single", tmp_path / "two"
    _wait([_worker(single, RUN)])  # 1 rank, accumulation 2
    _wait(_two_ranks(two, RUN))  # 2 ranks, accumulation 1
    _, ref = _final_weights(single)

    for source, procs, (old, new) in [(two, lambda d: [_worker(d, RUN)], (2, 1)),
                                      (single, lambda d: _two_ranks(d, RUN), (1, 2))]:
        run = _as_killed_after(source, 4, tmp_path / f"{old}-to-{new}")
        errs = _resumed(procs(run))
        assert f"world size changed from {old} to {new} ranks at step 4" in errs[0]
        assert all("world size changed" not in e for e in errs[1:])  # one line, from rank 0
        torch.testing.assert_close(_losses(run), _losses(single), rtol=1e-5, atol=1e-6)
        summary, got = _final_weights(run)
        assert [r["resumed_from"] for r in summary["ranks"]] == [4] * new
        meta = json.loads((run / "checkpoints" / "step_00000008" / "trainer.json").read_text())
        assert (meta["world_size"], meta["accumulation"], meta["world_history"]) == (new, 2 // new, [[0, old], [4, new]])
        assert sorted(p.name for p in (run / "checkpoints" / "step_00000008").glob("rng_rank*.pt")) == \
            [f"rng_rank{r}.pt" for r in range(new)]
        for k in ref:
            torch.testing.assert_close(got[k], ref[k], rtol=1e-4, atol=1e-5, msg=k)


def test_a_world_size_that_cannot_keep_the_batch_is_refused_in_one_line(tmp_path):
    cfg = load_config("tiny", overrides=RUN)  # 8 samples a step, 4 per device
    atomic_write_json(tmp_path / "checkpoints" / "step_00000004" / "trainer.json", {"step": 4, "world_size": 2})
    assert _resumable_accumulation(cfg, tmp_path, 1) == 2
    with pytest.raises(ConfigError, match=r"checkpointed on 2 ranks and cannot resume on 3: train.batch_size \(8\) "
                                          r"must be a multiple of train.per_device_batch x world size \(4 x 3\)"):
        _resumable_accumulation(cfg, tmp_path, 3)
