"""Training on CUDA: the `gpu` extra's kernels and FSDP with bf16 compute over two GPUs.

`gpu`-marked (left out of the default run); each skips in one line where its hardware is absent."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

WORKER = Path(__file__).with_name("train_worker.py")
RUN = ["align.weight=0", "train.steps=4", "train.checkpoint_every=4", "train.log_every=1", "train.batch_size=8",
       "train.per_device_batch=4", "track.wandb=disabled", "train.device=cuda", "train.precision=bf16"]


def _gpus(n: int):
    if torch.cuda.device_count() < n:
        pytest.skip(f"needs {n} CUDA device(s): torch sees {torch.cuda.device_count()}")


@pytest.mark.gpu
def test_gpu_extra_gives_qwen35_its_kernels():
    """With `pip install .[gpu]` transformers takes fla's chunk_gated_delta_rule and causal-conv1d,
    not the reference PyTorch fallbacks the paper-size Qwen3.5 warns about."""
    _gpus(1)
    from transformers.utils.import_utils import (
        is_causal_conv1d_available,
        is_flash_linear_attention_available,
    )

    assert is_flash_linear_attention_available(), "flash-linear-attention missing: pip install -e '.[gpu]'"
    assert is_causal_conv1d_available(), "causal-conv1d missing: pip install -e '.[gpu]' --no-build-isolation"


def _run(run_dir, overrides, env):
    return subprocess.Popen([sys.executable, str(WORKER), str(run_dir), *overrides],
                            env={**os.environ, **env}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


@pytest.mark.gpu
def test_fsdp_bf16_on_two_gpus_follows_one_gpu_with_accumulation(tmp_path):
    _gpus(2)
    single = _run(tmp_path / "single", RUN, {})
    assert single.wait(timeout=600) == 0, single.stderr.read().decode()[-3000:]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = str(s.getsockname()[1])
    procs = [_run(tmp_path / "fsdp", [*RUN, "train.strategy=fsdp"],
                  {"RANK": str(r), "LOCAL_RANK": str(r), "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1",
                   "MASTER_PORT": port}) for r in range(2)]
    codes = [p.wait(timeout=600) for p in procs]
    assert codes == [0, 0], [p.stderr.read().decode()[-3000:] for p in procs]
    losses = {k: [json.loads(x)["loss"] for x in (tmp_path / k / "metrics.jsonl").read_text().splitlines()]
              for k in ("single", "fsdp")}
    torch.testing.assert_close(losses["fsdp"], losses["single"], rtol=3e-2, atol=3e-2)  # bf16 compute
    final = json.loads((tmp_path / "fsdp" / "done.json").read_text())["final_checkpoint"]
    state = load_file(str(Path(final) / "model.safetensors"))
    assert {v.dtype for v in state.values()} == {torch.float32}  # the gathered masters, not bf16 copies
