"""Training curves from run folders' `metrics.jsonl` (the record `thaw train` keeps)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from analysis.figures import plt, save
from harness.errors import ThawError
from harness.tracking import MetricsLog

LOSSES = ("action_loss", "align_loss")


def load_metrics(run_dir: str | Path) -> pd.DataFrame:
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        raise ThawError(f"'{run_dir}' is not a training run folder (no metrics.jsonl)")
    return pd.DataFrame(MetricsLog(path).read())


def plot_curves(run_dirs: list[str | Path], stem: str | Path) -> list[Path]:
    """One panel per loss, one line per run (labelled by folder name)."""
    frames = {Path(d).name: load_metrics(d) for d in run_dirs}
    present = [k for k in LOSSES if any(k in f for f in frames.values())]
    fig, axes = plt.subplots(1, len(present), figsize=(5 * len(present), 3.5), squeeze=False)
    for ax, key in zip(axes[0], present, strict=True):
        for name, df in frames.items():
            if key in df:
                ax.plot(df["step"], df[key], label=name)
        ax.set_xlabel("step")
        ax.set_ylabel(key.replace("_", " "))
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    return save(fig, stem)
