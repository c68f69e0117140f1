"""Significance marks and counts in the paper tables: a cell compared with its baseline is marked
exactly when the method interval (training seeds, then matched episodes) excludes 0; one shared
training seed never marks; every table states runs, episodes and distinct scenes of our rows."""

import random

from results_fixtures import config, write_eval_run

from analysis.load import load_results
from paper_tables import render
from paper_tables.fill import fill
from paper_tables.specs import TABLES


def _gr1_store(root, ours_rate: float, train_seeds=(0, 1, 2)):
    """Table II's baseline and ours on 4 environments x 20 episodes, per training seed two eval
    seeds on one device: baseline 25%, ours `ours_rate`."""
    rng = random.Random(0)
    for key, weight, rate in (("baseline", 0.0, 0.25), ("ours", 0.5, ours_rate)):
        for t in train_seeds:
            cfg = {**config(weight=weight), "train": {"seed": t}}
            for s in (0, 1):
                write_eval_run(root, f"gr1-{key}-t{t}-s{s}", cfg, {"study": "main"}, "robocasa-gr1", s, "a100",
                               {"robocasa-gr1": [round(20 * rate)] * 4}, 20, f"ckpt-{key}-t{t}", rng=rng)
    return load_results(root)


def _ours(ft):
    (i,) = [i for i, row in enumerate(ft.spec.rows) if row.name == "Ours"]
    return ft.cells[i][1]


def test_a_clear_gain_is_marked_and_the_caption_says_what_the_mark_means(tmp_path):
    ft = fill(TABLES["II"], _gr1_store(tmp_path, 0.75))
    cell = _ours(ft)
    assert cell.against == "QwenGR00T, no distillation" and cell.vs.seeds == 3 and cell.vs.low > 0
    assert cell.significant and (cell.episodes, cell.scenes) == (480, 80)
    md, tex = render.markdown(ft), render.latex(ft)
    (line,) = [x for x in md.splitlines() if x.startswith("| Ours |")]
    assert "75.0** ± 0.0* (n=6)" in line
    assert "*: the 95% method interval of the difference from QwenGR00T, no distillation" in md
    assert "Ours 6 runs, 480 episodes, 80 distinct scenes" in md
    assert r"\std{0.0}$^{*}$" in tex and r"\footnotesize $^{*}$: the 95\% method interval" in tex
    (row,) = [r for r in render.csv_rows(ft) if r["row"] == "Ours" and r["column"] != "Size"]
    assert row["significant"] is True and row["vs_seeds"] == 3 and row["scenes"] == 80
    # the baseline row is not compared with anything: no mark, no interval
    base = [r for r in render.csv_rows(ft) if r["row"] == "QwenGR00T, no distillation" and r["kind"] == "measured"]
    assert base[0]["significant"] is None and base[0]["vs_low"] is None


def test_no_gain_and_one_training_seed_carry_no_mark(tmp_path):
    same = fill(TABLES["II"], _gr1_store(tmp_path / "same", 0.25))
    assert _ours(same).vs.low <= 0 <= _ours(same).vs.high and not _ours(same).significant
    assert "*" not in render.markdown(same).split("\n\n")[0].replace("**", "")  # the table itself: no mark
    one = fill(TABLES["II"], _gr1_store(tmp_path / "one", 0.75, train_seeds=(0,)))
    cell = _ours(one)
    assert cell.vs.seeds == 1 and cell.vs.low > 0 and not cell.significant  # a checkpoint claim, not a method one
    assert any("make no method claim" in n for n in one.footnotes)
