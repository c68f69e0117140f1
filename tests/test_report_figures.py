"""The reproduction's figures say which run is which: every student its own line, every checkpoint its arm."""

import json

import pandas as pd

from analysis.curves import curves_figure, run_names
from analysis.plots import plt, spread_figure


def _run(folder, losses):
    folder.mkdir(parents=True)
    rows = [{"step": i * 10, "action_loss": v} for i, v in enumerate(losses)]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


def test_students_in_folders_of_one_name_are_separate_lines(tmp_path):
    # a sweep's runs all end in ".../<cell>/train": keyed by that name alone they collapse into one
    dirs = [_run(tmp_path / cell / "train", [1.0 - 0.1 * k, 0.5]) for k, cell in enumerate(("c0", "c1", "c2"))]
    assert run_names(dirs) == ["c0/train", "c1/train", "c2/train"]
    fig = curves_figure(dirs, labels=["baseline, seed 0", "baseline, seed 1", "distilled-wm, seed 0"])
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 3
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["baseline, seed 0", "baseline, seed 1",
                                                                  "distilled-wm, seed 0"]
    assert ax.get_lines()[0].get_ydata()[0] == 1.0 and ax.get_lines()[2].get_ydata()[0] == 0.8
    plt.close(fig)
    unlabelled = curves_figure(dirs)
    assert [t.get_text() for t in unlabelled.axes[0].get_legend().get_texts()] == ["c0/train", "c1/train", "c2/train"]
    plt.close(unlabelled)


def test_the_spread_figure_names_checkpoints_by_arm_and_seed():
    scores = pd.DataFrame({"checkpoint_id": ["ckpt-9f", "ckpt-9f", "ckpt-1a", "ckpt-1a"],
                           "device_slot": ["local-a"] * 4, "eval_seed": [0, 1, 0, 1], "avg": [10.0, 20.0, 0.0, 5.0]})
    fig = spread_figure(scores, labels={"ckpt-9f": "baseline, seed 0", "ckpt-1a": "distilled-wm, seed 0"})
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert ticks == ["baseline, seed 0", "distilled-wm, seed 0"]
    assert not any("ckpt" in t for t in ticks)
    plt.close(fig)


def test_the_spread_figure_orders_seeds_by_number_and_widens_with_checkpoints():
    ids = [f"ckpt-{s:02d}" for s in range(24)]
    scores = pd.DataFrame({"checkpoint_id": ids, "device_slot": ["local-a"] * 24, "eval_seed": [0] * 24,
                           "avg": [float(s) for s in range(24)]})
    labels = {ck: f"baseline, seed {s}" for s, ck in enumerate(ids)}
    fig = spread_figure(scores, labels=labels)
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert ticks == [f"baseline, seed {s}" for s in range(24)]  # seed 2 before seed 10
    few = spread_figure(scores.iloc[:2], labels=labels)
    assert fig.get_figwidth() > few.get_figwidth() == 5.0
    plt.close(fig)
    plt.close(few)
