"""Runs one tiny training run in its own process (for kill/resume and DDP tests).

usage: python train_worker.py RUN_DIR KEY=VALUE ...
"""

import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, os.path.dirname(__file__))

import torch  # noqa: E402
from helpers import SyntheticDataset  # noqa: E402

from harness.config import load_config  # noqa: E402
from harness.train import train  # noqa: E402

if __name__ == "__main__":
    torch.set_num_threads(1)
    run_dir, overrides = sys.argv[1], sys.argv[2:]
    cfg = load_config("tiny", overrides=["track.wandb=disabled", *overrides])
    train(cfg, run_dir, SyntheticDataset(cfg, n=24), progress=False)
