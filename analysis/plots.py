"""Plots of results, PNG and PDF (matplotlib, Agg backend: no display needed).

Each function takes DataFrames from analysis.load/aggregate and a path stem; it writes
`<stem>.png` and `<stem>.pdf` atomically and returns both paths. An empty input still draws
a labelled, empty figure, so a figure set regenerates from any store.
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from analysis.aggregate import summarize  # noqa: E402
from analysis.trials import wilson  # noqa: E402
from harness.io import atomic_write  # noqa: E402


def save(fig, stem: str | Path) -> list[Path]:
    stem = Path(stem)
    out = [atomic_write(stem.with_suffix(f".{ext}"),
                        lambda tmp, ext=ext: fig.savefig(tmp, format=ext, dpi=150, bbox_inches="tight"))
           for ext in ("png", "pdf")]
    plt.close(fig)
    return out


def _empty(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} in the results", ha="center", va="center", transform=ax.transAxes)


def per_task_bars(episodes: pd.DataFrame, stem, title: str = "Per-task success") -> list[Path]:
    """Success per task pooled over the given runs' episodes, with Wilson 95% intervals."""
    fig, ax = plt.subplots(figsize=(max(4, 0.3 * episodes["task"].nunique() + 2), 3))
    if episodes.empty:
        _empty(ax, "episodes")
    else:
        g = episodes.groupby("task", sort=True)["success"].agg(["sum", "count"])
        rate = 100 * g["sum"] / g["count"]
        ci = [wilson(int(k), int(n)) for k, n in zip(g["sum"], g["count"], strict=True)]
        err = [[r - 100 * lo for r, (lo, _) in zip(rate, ci, strict=True)],
               [100 * hi - r for r, (_, hi) in zip(rate, ci, strict=True)]]
        ax.bar(range(len(g)), rate, yerr=err, capsize=2, color="#4c72b0")
        ax.set_xticks(range(len(g)), g.index, rotation=90, fontsize=6)
        ax.set_ylim(0, 105)
    ax.set_ylabel("success (%)")
    ax.set_title(title, fontsize=9)
    return save(fig, stem)


def seed_device_spread(scores: pd.DataFrame, stem, metric: str = "avg", labels: dict[str, str] | None = None
                       ) -> list[Path]:
    """Each checkpoint's protocol runs: one marker per (eval seed, device slot). `labels`: checkpoint id
    -> what to call it on the axis (e.g. its arm and training seed); unlisted ones keep their id."""
    return save(spread_figure(scores, metric, labels), stem)


def spread_figure(scores: pd.DataFrame, metric: str = "avg", labels: dict[str, str] | None = None):
    """The figure seed_device_spread saves."""
    n = scores["checkpoint_id"].nunique() if not scores.empty else 0
    fig, ax = plt.subplots(figsize=(max(5.0, 1.0 + 0.22 * n), 3))  # a column per checkpoint stays readable
    if scores.empty:
        _empty(ax, "eval runs")
    else:
        ckpts = sorted(scores["checkpoint_id"].astype(str).unique(), key=lambda ck: _natural((labels or {}).get(ck, ck)))
        slots = sorted(scores["device_slot"].astype(str).unique())
        markers, colours = "osD^v<>", plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for i, ck in enumerate(ckpts):
            sel = scores[scores["checkpoint_id"].astype(str) == ck]
            for j, slot in enumerate(slots):
                s = sel[sel["device_slot"].astype(str) == slot]
                ax.scatter([i + 0.08 * (j - (len(slots) - 1) / 2)] * len(s), s[metric], marker=markers[j % 7],
                           color=colours[j % len(colours)], label=slot if i == 0 else None, s=18)
                for seed, v in zip(s["eval_seed"], s[metric], strict=True):
                    ax.annotate(str(seed), (i + 0.08 * (j - (len(slots) - 1) / 2), v), fontsize=5,
                                xytext=(3, 0), textcoords="offset points")
        names = [(labels or {}).get(ck, ck) for ck in ckpts]
        ax.set_xticks(range(len(ckpts)), names, rotation=30, ha="right", fontsize=6)
        ax.legend(title="device slot (label: seed)", fontsize=6, title_fontsize=6)
    ax.set_ylabel("success (%)")
    ax.set_title("Seed x device spread of each checkpoint", fontsize=9)
    return fig


def _natural(text: str) -> tuple:
    """Sort key that orders the numbers inside a label by value: "seed 2" before "seed 10"."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", text))


def success_vs(scores: pd.DataFrame, key: str, stem, label: str | None = None, order=None) -> list[Path]:
    """Mean +- std (ddof=1) of run scores against a config key (aligned layer, lambda)."""
    fig, ax = plt.subplots(figsize=(4, 3))
    if scores.empty or key not in scores:
        _empty(ax, f"runs with {key}")
    else:
        groups = {str(k): summarize(g["avg"]) for k, g in scores.groupby(scores[key].astype(str))}
        names = [o for o in (order or sorted(groups)) if o in groups]
        xs = range(len(names))
        ax.errorbar(xs, [groups[n].mean for n in names], yerr=[groups[n].std or 0 for n in names], fmt="o-",
                    capsize=3)
        for x, n in zip(xs, names, strict=True):
            ax.annotate(f"n={groups[n].n}", (x, groups[n].mean), fontsize=6, xytext=(4, -8), textcoords="offset points")
        ax.set_xticks(list(xs), names)
    ax.set_xlabel(label or key)
    ax.set_ylabel("success (%)")
    return save(fig, stem)

