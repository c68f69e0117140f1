"""Training curves from run folders' `metrics.jsonl` (the record `thaw train` keeps)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from analysis.plots import plt, save
from harness.errors import ThawError
from harness.tracking import MetricsLog

LOSSES = ("action_loss", "align_loss")


def load_metrics(run_dir: str | Path) -> pd.DataFrame:
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        raise ThawError(f"'{run_dir}' is not a training run folder (no metrics.jsonl)")
    import math

    rows = MetricsLog(path).read()
    for i, row in enumerate(rows, 1):
        if not isinstance(row, dict) or not isinstance(row.get("step"), int):
            raise ThawError(f"{path}: row {i} is not a metrics record (a JSON object with an integer 'step'): "
                            f"{str(row)[:60]!r}")
        bad = [k for k in LOSSES if isinstance(row.get(k), float) and not math.isfinite(row[k])]
        if bad:
            raise ThawError(f"{path}: step {row['step']} has {bad[0]}={row[bad[0]]!r}, not a finite number: "
                            "that run diverged or its log is damaged")
    return pd.DataFrame(rows)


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
