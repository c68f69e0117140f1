"""The paper's figures from the results and the table specs (`thaw figures`).

teaser_a: LIBERO four-suite mean vs parameter count (Table I quoted rows + ours, highlighted)
teaser_b: inference memory of each policy against a 32 GB RTX 5090 (numbers from the paper's text)
layer: success vs aligned layer (Table V runs); lambda: success vs lambda (runs tagged study=lambda)
per_task: per-task success of our distilled LIBERO runs, Wilson CIs; spread: seed x device per checkpoint
"""

from __future__ import annotations

import re
from pathlib import Path

from analysis import plots as fig
from analysis.filters import mask
from analysis.load import Results
from paper_tables.fill import fill, scores_for
from paper_tables.spec import Text
from paper_tables.specs import TABLES

# GB per inference, as stated in the paper's introduction (Sec. I)
MEMORY_GB = {"Ours (0.8B)": 1.86, "DreamZero": 45.9}
CARD_GB = 32


def _params(text: str) -> float | None:
    m = re.fullmatch(r"(\d+(?:\.\d+)?)B", text.strip())
    return float(m.group(1)) if m else None


def teaser_a(res: Results, scores, stem) -> list[Path]:
    import matplotlib.pyplot as plt

    ft = fill(TABLES["I"], res, scores)
    f, ax = plt.subplots(figsize=(4.5, 3.2))
    for row, cells in zip(ft.spec.rows, ft.cells, strict=True):
        size = _params(row.cells[0].text) if isinstance(row.cells[0], Text) else None
        avg = cells[-1]
        value = avg.value if avg.value is not None else (avg.paper[0] if avg.kind == "measured" and avg.paper else None)
        if size is None or value is None:
            continue
        ours = row.name == "Ours"
        ax.scatter(size, value, s=60 if ours else 20, color="#d62728" if ours else "#4c72b0", zorder=3 if ours else 2,
                   marker="*" if ours else "o")
        label = row.name + (" (paper)" if avg.kind == "measured" and avg.value is None else "")
        ax.annotate(label, (size, value), fontsize=5, xytext=(3, 2), textcoords="offset points")
    ax.set_xscale("log")
    ticks = [0.5, 1, 2, 4, 8, 16]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("parameters (B)")
    ax.set_ylabel("LIBERO four-suite mean SR (%)")
    ax.set_title("(a) accuracy vs size", fontsize=9)
    return fig.save(f, stem)


def teaser_b(stem) -> list[Path]:
    import matplotlib.pyplot as plt

    f, ax = plt.subplots(figsize=(4, 2.4))
    names = list(MEMORY_GB)
    ax.barh(names, [MEMORY_GB[n] for n in names], color=["#d62728", "#7f7f7f"])
    ax.axvline(CARD_GB, color="k", linestyle="--")
    ax.text(CARD_GB, -0.45, f" {CARD_GB} GB RTX 5090", fontsize=6)
    ax.set_xlabel("inference memory (GB)")
    ax.set_title("(b) what one inference costs", fontsize=9)
    return fig.save(f, stem)


def write_figures(res: Results, out: Path) -> list[Path]:
    scores = scores_for(res)
    paths = teaser_a(res, scores, out / "teaser_a_libero_vs_params")
    paths += teaser_b(out / "teaser_b_memory")
    flat = scores.reset_index()
    layer = flat[mask(flat, ["tag.study=layer"])] if "tag.study" in flat else flat.iloc[:0]
    paths += fig.success_vs(layer, "align.layer", out / "success_vs_layer", "aligned layer",
                            order=["8", "1/3", "12", "1/2", "16", "2/3", "24", "final"])
    lam = flat[mask(flat, ["tag.study=lambda"])] if "tag.study" in flat else flat.iloc[:0]
    paths += fig.success_vs(lam, "align.weight", out / "success_vs_lambda", "lambda (align.weight)")
    ours = fill(TABLES["I"], res, scores).cells[-1][-1].runs
    eps = res.episodes[res.episodes["run_id"].isin(ours)]
    paths += fig.per_task_bars(eps, out / "per_task_ours_libero", "Ours on LIBERO: per-task success (95% Wilson CI)")
    paths += fig.seed_device_spread(flat.dropna(subset=["avg"]) if "avg" in flat else flat, out / "seed_device_spread")
    return paths
