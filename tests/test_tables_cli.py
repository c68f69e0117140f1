"""`thaw tables`, `thaw figures`, `thaw trials`, `thaw variance` through the real CLI, on stores the
tests build: empty, tiny-preset runs like the tiny sweeps write, and bad input."""

import random

import pytest
from results_fixtures import PROTOCOL, spread, write_eval_run

from harness.cli import main
from harness.config import config_to_dict, load_config


def tiny_sweep_store(root):
    """Runs with the resolved configs of the tiny presets, tagged by study as the sweeps tag them."""
    rng = random.Random(0)
    cfg = {p: config_to_dict(load_config(p, overrides=["align.teacher=cosmos3-nano"]))
           for p in ("tiny", "tiny-qwen35", "tiny-internvl")}
    i = 0

    def run(preset, study, bench, overrides=(), protocol=PROTOCOL[:1]):
        nonlocal i
        c = config_to_dict(load_config(preset, overrides=["align.teacher=cosmos3-nano", *overrides]))
        suites = {"libero": [(s, 2) for s in ("libero_spatial", "libero_object", "libero_goal", "libero_10")],
                  "robocasa-gr1": [("robocasa-gr1", 3)]}[bench]
        for seed, slot in protocol:
            i += 1
            tasks = {s: spread(rng.randint(2, 8), n, 4, rng) for s, n in suites}
            write_eval_run(root, f"tiny-{i:03d}", c, {"study": study, "sweep": f"tiny-{study}"}, bench, seed, slot,
                           tasks, 4, f"ckpt-{preset}-{study}-{'-'.join(overrides)}", rng=rng)

    for preset in cfg:  # Table IV: student x with/without alignment
        run(preset, "students", "robocasa-gr1", ["align.weight=0"])
        run(preset, "students", "robocasa-gr1")
    for layer in ("1/3", "1/2", "2/3", "final"):  # Table V
        run("tiny-qwen35", "layer", "robocasa-gr1", [f"align.layer={layer}"])
    for lam in ("0.1", "0.5", "1.0"):  # the lambda sweep
        run("tiny-qwen35", "lambda", "robocasa-gr1", [f"align.weight={lam}"])
    run("tiny-qwen35", "main", "libero", protocol=PROTOCOL[:2])  # only 2 of the 4 protocol runs
    run("tiny-qwen35", "main", "libero", ["align.weight=0"], protocol=PROTOCOL)


def test_empty_store_gives_quoted_rows_and_missing_ours(tmp_path, capsys):
    (tmp_path / "results").mkdir()
    assert main(["tables", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "t")]) == 0
    tex = (tmp_path / "t" / "table_I.tex").read_text()
    assert r"OpenVLA \cite{kim2025openvla} & 7B & 84.7 & 88.4 & 79.2 & 53.7 & 76.5 \\" in tex
    assert r"\textbf{Ours} & 0.8B & -- & -- & -- & -- & -- \\" in tex
    md = (tmp_path / "t" / "table_II.md").read_text()
    assert "| Ours | 0.8B | -- (no runs) |" in md
    assert {"table_III.csv", "table_III.md", "table_III.tex", "table_VI_reproduced.tex"} <= {
        p.name for p in (tmp_path / "t").iterdir()}
    assert len(list((tmp_path / "t").iterdir())) == 6 * 3 * 2


def test_tiny_sweep_store_regenerates_tables_and_figures(tmp_path, capsys):
    root = tmp_path / "results"
    tiny_sweep_store(root)
    assert main(["tables", "--results", str(root), "--out", str(tmp_path / "t")]) == 0
    iv = (tmp_path / "t" / "table_IV.md").read_text()
    assert "| InternVL | 1B |" in iv and "(n=1)" in iv and "no runs" not in iv
    v = (tmp_path / "t" / "table_V.csv").read_text().splitlines()
    assert sum(",measured," in line and ",1,1," in line for line in v) == 4  # every layer filled, n=1 of 1
    # Table I's distilled row has 2 of the 4 protocol runs: it says so instead of a bare number
    tex = (tmp_path / "t" / "table_I.tex").read_text()
    ours = next(line for line in tex.splitlines() if line.startswith(r"\textbf{Ours}"))
    assert ours.count(r"\textsuperscript{n=2/4}") == 5
    base = next(line for line in tex.splitlines() if line.startswith("QwenGR00T, no distillation"))
    assert "textsuperscript" not in base and base.count(r"\std{") == 5
    repro = (tmp_path / "t" / "table_I_reproduced.md").read_text()
    assert "| Ours | Avg. | 97.9 ± 0.5 |" in repro
    assert main(["figures", "--results", str(root), "--out", str(tmp_path / "f")]) == 0
    names = sorted(p.name for p in (tmp_path / "f").iterdir())
    assert len(names) == 12 and all((tmp_path / "f" / n).stat().st_size > 1000 for n in names)
    assert main(["variance", "--results", str(root), "--checkpoint", "ckpt-tiny-qwen35-main-align.weight=0"]) == 0
    out = capsys.readouterr().out
    assert "from 2 seeds x 2 device slots" in out and "protocol runs per arm" in out
    assert main(["variance", "--results", str(root), "--compare", "ckpt-tiny-qwen35-main-align.weight=0",
                 "ckpt-tiny-qwen35-main-"]) == 0
    assert "2 seed x device pairs, 8 tasks" in capsys.readouterr().out


def test_spec_key_no_run_has_is_named(tmp_path, capsys):
    root = tmp_path / "results"
    tiny_sweep_store(root)
    assert main(["tables", "--results", str(root), "--out", str(tmp_path / "t"), "--where", "align.weigth=0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "align.weigth" in err and "did you mean 'align.weight'" in err
    assert main(["tables", "--results", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["tables", "--results", str(root), "--table", "VII"]) == 2
    assert "unknown table 'VII'" in capsys.readouterr().err


def test_trials_add_import_and_table_iii(tmp_path, capsys):
    root = tmp_path / "results"
    root.mkdir()
    assert main(["trials", "add", "--results", str(root), "--policy", "thaw-0.8b", "--task", "fruit",
                 "--platform", "agilex-nero", *(["1"] * 28 + ["0"] * 2)]) == 0
    csv = tmp_path / "t.csv"
    csv.write_text("policy,task,platform,success\n" + "".join(f"thaw-0.8b,egg,agilex-nero,{int(i < 18)}\n"
                                                                for i in range(30)))
    assert main(["trials", "import", "--results", str(root), str(csv)]) == 0
    assert main(["trials", "show", "--results", str(root)]) == 0
    assert "93.3%  28/30  95% Wilson CI [78.7, 98.2]" in capsys.readouterr().out
    assert main(["tables", "--results", str(root), "--out", str(tmp_path / "t"), "--table", "III"]) == 0
    md = (tmp_path / "t" / "table_III.md").read_text()
    assert "| Ours | 0.8B | **93.3** (28/30, 95% CI 78.7-98.2) | **60.0** (18/30, 95% CI 42.3-75.4) | -- (no trials) |" in md
    bad = tmp_path / "bad.csv"
    bad.write_text("policy,task,platform,success\nthaw-0.8b,egg,agilex-nero,maybe\n")
    assert main(["trials", "import", "--results", str(root), str(bad)]) == 2
    assert "bad.csv:2: success must be" in capsys.readouterr().err
    bad.write_text("policy,task,success\nx,y,1\n")
    assert main(["trials", "import", "--results", str(root), str(bad)]) == 2
    assert "missing column 'platform'" in capsys.readouterr().err


def test_a_trial_record_changed_after_it_was_written_is_refused(tmp_path, capsys):
    from harness.results import trials_path

    root = tmp_path / "results"
    root.mkdir()
    # a record from before the seal: read as it is, and sealed by the next recording
    trials_path(root).write_text('{"note": "", "platform": "p", "policy": "a", "success": true, "task": "t", '
                                 '"trial": 0}\n')
    assert main(["trials", "add", "--results", str(root), "--policy", "a", "--task", "t", "--platform", "p",
                 "1", "0"]) == 0
    text = trials_path(root).read_text()
    assert text.count("\n") == 4 and '"trials_sha256"' in text.splitlines()[-1]
    assert main(["trials", "show", "--results", str(root)]) == 0
    assert "66.7%  2/3" in capsys.readouterr().out
    # one outcome flipped on disk: refused in one line, not counted
    trials_path(root).write_text(text.replace('"success": false', '"success": true', 1))
    assert main(["trials", "show", "--results", str(root)]) == 2
    err = capsys.readouterr().err
    assert "its trials differ from the digest its last line records" in err and len(err.strip().splitlines()) == 1
    assert main(["tables", "--results", str(root), "--out", str(tmp_path / "t"), "--table", "III"]) == 2
    # a deliberate edit is kept by removing the seal; the next recording seals it again
    trials_path(root).write_text("".join(text.replace('"success": false', '"success": true', 1)
                                         .splitlines(keepends=True)[:-1]))
    assert main(["trials", "add", "--results", str(root), "--policy", "a", "--task", "t", "--platform", "p",
                 "1"]) == 0
    capsys.readouterr()
    assert main(["trials", "show", "--results", str(root)]) == 0
    assert "100.0%  4/4" in capsys.readouterr().out


def test_bench_prints_figures(capsys):
    assert main(["bench-tables", "--rows", "20000"]) == 0
    out = capsys.readouterr().out
    assert "total, episodes to all tables" in out and "eval runs" in out


@pytest.mark.parametrize("bad", ["align.weight>x", "no operator"])
def test_bad_filter_syntax(tmp_path, capsys, bad):
    (tmp_path / "r").mkdir()
    assert main(["tables", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "t"), "--where", bad]) == 2
    assert "filter" in capsys.readouterr().err


def test_a_spec_filter_on_a_key_no_run_has_is_named(tmp_path):
    import dataclasses

    from analysis.load import load_results
    from harness.errors import ThawError
    from paper_tables.fill import fill
    from paper_tables.specs import TABLES

    tiny_sweep_store(tmp_path)
    spec = dataclasses.replace(TABLES["IV"], filters=("tag.stduy=students",))
    with pytest.raises(ThawError, match=r"table IV 'tag.stduy=students' names key 'tag.stduy'.*did you mean 'tag.study'"):
        fill(spec, load_results(tmp_path))


def test_training_curves_from_a_run_folder(tmp_path, capsys):
    from harness.cli import main
    from harness.tracking import MetricsLog

    run = tmp_path / "run"
    run.mkdir()
    log = MetricsLog(run / "metrics.jsonl")
    for step in range(20):
        log.append({"step": step, "action_loss": 1.0 / (step + 1), "align_loss": 0.5, "loss": 1.0})
    assert main(["curves", str(run), "--out", str(tmp_path / "fig" / "curves")]) == 0
    png = tmp_path / "fig" / "curves.png"
    assert png.stat().st_size > 5000 and (tmp_path / "fig" / "curves.pdf").is_file()
    assert main(["curves", str(tmp_path / "nothing")]) == 2
    assert "is not a training run folder" in capsys.readouterr().err
