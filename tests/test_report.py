"""The one-page recipe report: numbers from the store, a verdict that follows the CI, MD + HTML."""

import random

from results_fixtures import write_eval_run

from analysis.load import load_results
from analysis.report import Group, recipe_report


def _store(tmp_path, base_k, dist_k, per_task=50):
    rng = random.Random(0)
    for variant, weight, k in (("base", 0.0, base_k), ("dist", 0.5, dist_k)):
        for train_seed in (0, 1):
            cfg = {"align": {"weight": weight, "teacher": "thaw-wm" if weight else None}, "train": {"seed": train_seed}}
            for seed in (0, 1):
                for slot in ("local-a", "local-b"):
                    write_eval_run(tmp_path, f"eval-{variant}-{train_seed}-{seed}-{slot}", cfg, {"study": "main"},
                                   "tabletop-mini", seed, slot, {"tabletop-mini": k}, per_task,
                                   f"ckpt-{variant}-{train_seed}", rng=rng)
    return load_results(tmp_path)


GROUPS = [Group("baseline", ("align.weight=0",)), Group("distilled", ("align.teacher=thaw-wm",))]


def test_report_states_means_and_a_verdict_that_follows_the_evidence(tmp_path):
    clear = _store(tmp_path / "clear", base_k=[10, 15, 20], dist_k=[40, 45, 48])
    rep = recipe_report(clear, GROUPS, "THAW tiny", stage_times=[("train", 12.0), ("eval", 30.5)])
    md = rep.markdown(tmp_path)
    assert "| baseline | 30.0 ± 0.0 | 8 | 1 | 1200 |" in md  # (10+15+20)/3/50 = 30 %
    assert "resolved: better" in md and "total | 42.5" in md
    same = _store(tmp_path / "same", base_k=[25, 25, 25], dist_k=[25, 26, 24])
    md = recipe_report(same, GROUPS, "THAW tiny").markdown(tmp_path)
    assert "not resolved: the interval includes 0" in md and "smallest gain" in md


def test_report_writes_markdown_and_standalone_html(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = _store(tmp_path / "s", base_k=[10, 15, 20], dist_k=[40, 45, 48])
    fig_path = tmp_path / "out" / "fig.png"
    fig_path.parent.mkdir()
    plt.plot([0, 1], [1, 0])
    plt.savefig(fig_path)
    rep = recipe_report(res, GROUPS, "THAW tiny", figures=[(fig_path, "a line")])
    md, page = rep.write(tmp_path / "out")
    assert "![a line](fig.png)" in md.read_text()
    text = page.read_text()
    assert "data:image/png;base64," in text and len(text) > fig_path.stat().st_size


def test_report_command(tmp_path, capsys):
    from harness.cli import main

    _store(tmp_path / "s", base_k=[10, 15, 20], dist_k=[40, 45, 48])
    argv = ["report", "--results", str(tmp_path / "s"), "--out", str(tmp_path / "out"),
            "--group", "baseline:align.weight=0", "--group", "distilled:align.teacher=thaw-wm"]
    assert main(argv) == 0
    assert "resolved: better" in (tmp_path / "out" / "report.md").read_text()
    assert main([*argv[:-4], "--group", "nolabel"]) == 2
    assert "must look like LABEL:FILTER" in capsys.readouterr().err
