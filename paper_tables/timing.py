"""`thaw bench-tables`: time to aggregate N episode rows into every paper table.

Builds an in-memory store of eval runs shaped like the paper's protocol (LIBERO runs of
4 suites x 10 tasks x 50 episodes, GR1 runs of 24 envs x 20 episodes, across the studies every
table reads), then times episode -> run aggregation and filling + rendering all six tables.
Loading from disk is timed separately, for a smaller store, because JSON parsing is not the
aggregation this measures.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from analysis.load import Results, frames
from harness.benchmarks.records import get
from paper_tables import render
from paper_tables.fill import fill, scores_for
from paper_tables.specs import TABLES

LIBERO = [(s, 10, get("libero").episodes_per_task) for s in get("libero").columns]
GR1 = [("robocasa-gr1", 24, get("robocasa-gr1").episodes_per_task)]
# (study, benchmark, family, weight, teacher, layer): the run kinds the tables read
KINDS = [
    ("main", "libero", "qwen3_5", 0.0, None, "final"), ("main", "libero", "qwen3_5", 0.5, "cosmos3-nano", "final"),
    ("teacher", "libero", "qwen3_5", 0.5, "fast-wam", "final"), ("teacher", "libero", "qwen3_5", 0.5, "vjepa2-ac", "final"),
    ("main", "robocasa-gr1", "qwen3_5", 0.0, None, "final"), ("main", "robocasa-gr1", "qwen3_5", 0.5, "cosmos3-nano", "final"),
    *[("students", "robocasa-gr1", f, w, "cosmos3-nano" if w else None, "final")
      for f in ("qwen3_5", "internvl", "qwen3_vl") for w in (0.0, 0.5)],
    *[("layer", "robocasa-gr1", "qwen3_5", 0.5, "cosmos3-nano", layer) for layer in ("1/3", "1/2", "2/3", "final")],
]


def synthetic(rows: int, seed: int = 0) -> Results:
    rng = np.random.default_rng(seed)
    run_rows, parts, total, i = [], [], 0, 0
    while total < rows:
        study, bench, family, weight, teacher, layer = KINDS[i % len(KINDS)]
        layout = LIBERO if bench == "libero" else GR1
        run_id = f"bench-{i:06d}"
        run_rows.append({"run_id": run_id, "kind": "eval", "benchmark": bench, "eval_seed": (i // len(KINDS)) % 2,
                         "device_slot": ("a100", "rtx5090")[(i // (2 * len(KINDS))) % 2],
                         "checkpoint_id": f"ckpt-{i % len(KINDS)}", "tag.study": study,
                         "model.backbone.family": family, "align.weight": weight, "align.teacher": teacher,
                         "align.layer": layer})
        for suite, tasks, eps in layout:
            n = tasks * eps
            parts.append(pd.DataFrame({
                "run_id": run_id, "suite": suite,
                "task": np.repeat([f"{suite}_{t}" for t in range(tasks)], eps),
                "episode": np.tile(np.arange(eps), tasks), "seed": np.arange(n),
                "success": rng.random(n) < (0.9 if bench == "libero" else 0.5),
                "steps": 100, "return": None, "wall_s": 1.0}))
            total += n
        i += 1
    episodes = pd.concat(parts, ignore_index=True)
    res = frames(run_rows, [])
    for col in ("run_id", "suite", "task"):
        episodes[col] = episodes[col].astype("category")
    res.episodes = episodes
    return res


def run_bench(rows: int = 1_000_000, seed: int = 0) -> str:
    t0 = time.perf_counter()
    res = synthetic(rows, seed)
    t1 = time.perf_counter()
    scores = scores_for(res)
    t2 = time.perf_counter()
    text = 0
    for spec in TABLES.values():
        ft = fill(spec, res, scores)
        text += len(render.latex(ft)) + len(render.markdown(ft)) + len(render.to_csv(render.csv_rows(ft)))
        text += len(render.reproduced_markdown(ft))
    t3 = time.perf_counter()
    return (f"episodes {len(res.episodes):,} in {len(res.evals):,} eval runs (built in {t1 - t0:.2f} s)\n"
            f"aggregate episodes -> task -> suite -> run scores: {t2 - t1:.3f} s\n"
            f"fill + render all {len(TABLES)} tables (LaTeX, Markdown, CSV, reproduced): {t3 - t2:.3f} s\n"
            f"total, episodes to all tables: {t3 - t1:.3f} s (goal < 5 s)")
