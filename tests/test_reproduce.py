"""`thaw reproduce --quick`: every stage of the recipe end to end, then a re-run that does nothing."""

import json
import os
import re

import pytest

pytest.importorskip("robosuite")
pytest.importorskip("submitit")


def test_reproduce_quick_end_to_end(tmp_path, capsys):
    from harness.cli import main

    out = tmp_path / "repro"
    tqdm_env = os.environ.get("TQDM_DISABLE")
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    first = capsys.readouterr()
    assert "%|" not in first.err  # no stage drew a progress bar
    # the duration announced comes from costs measured on this machine, and is kept beside the stages' times
    assert re.search(r"estimated on this machine: about [\d.]+ min for demos, corpus", first.out)
    estimate = json.loads((out / "estimate.json").read_text())
    assert set(estimate["stages"]) == {"demos", "corpus", "teachers", "sweep", "perturbed", "analysis"}
    assert all(v > 0 for v in estimate["unit_costs"].values())
    assert os.environ.get("TQDM_DISABLE") == tqdm_env  # and the switch is this run's only
    stages = json.loads((out / "stages.json").read_text())
    assert set(stages) == {"demos", "corpus", "teachers", "sweep", "perturbed", "analysis"}
    assert all(s["done"] and s["seconds"] > 0 for s in stages.values())

    report = (out / "report" / "report.md").read_text()
    rows = re.findall(r"^\| (baseline|distilled-wm|distilled-control)( \(camera\))? \| ([^|]+) \| (\d+) \| 1 \| (\d+) "
                      r"\| (\d+) \| (\d+) \|$", report, re.M)
    assert len(rows) == 6, report
    for _, _, sr, n, episodes, scenes, errors in rows:
        assert int(n) >= 1 and int(episodes) >= 1  # n stated, with the episodes behind it
        assert 1 <= int(scenes) <= int(episodes) and int(errors) == 0  # and the distinct scenes, and no errors
        mean = float(sr.split()[0])
        assert 0.0 <= mean <= 100.0
    assert report.count("paired bootstrap CI") == 5  # each arm vs baseline (plain and perturbed), wm vs control
    assert "## What this run resolved" in report and "distilled-wm − distilled-control" in report
    assert "play corpus of 6 episodes" in report  # the teachers' own data: 2 per task of the suite
    # the stage table's total is every stage's, the analysis included
    times = dict(re.findall(r"^\| (\w+) \| ([\d.]+) \|$", report, re.M))
    # (each shown to 0.1 s, the total too: they agree within half a tenth per figure)
    assert "analysis" in times and float(times["total"]) == pytest.approx(
        sum(float(v) for k, v in times.items() if k != "total"), abs=0.05 * len(times) + 1e-9)
    # how far ahead the world model predicts, against copying the present (in all and per view), and the
    # probe of its features
    assert re.search(r"predicts the frame 4 steps ahead with MSE [\d.]+, against [\d.]+ for copying the present "
                     r"frame \([\d.]+x; agentview [\d.]+x, wrist [\d.]+x\)", report)
    probe = json.loads((out / "report" / "probe.json").read_text())
    assert set(probe["scores"]) == {"world-model teacher", "control teacher", "baseline student (seed 0)",
                                "copy the present position"}
    assert "A linear probe (ridge regression) of the moved object's world position 4 steps ahead" in report
    # the environment the figures came from, read from the evaluations' fingerprints
    import torch

    env_line = re.search(r"^Environment: evaluated on (.+?) \(torch's CPU kernels: (\w+)(?:; capped by [^;]+)?; renderer .+?\), with "
                         r"torch (\S+), .*robosuite \S+, numpy \S+, Python ", report, re.M)
    assert env_line and env_line.group(2) == torch.backends.cpu.get_cpu_capability()
    assert env_line.group(3).rstrip(",") == torch.__version__ and "unrecorded" not in env_line.group(0)
    html = (out / "report" / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 1
    curves = out / "report" / "figures" / "training_curves.png"
    assert curves.stat().st_size > 10_000
    assert (out / "report" / "tables" / "table_I.tex").is_file()

    capsys.readouterr()
    published = tmp_path / "published"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress", "--publish", str(published)]) == 0
    again = capsys.readouterr().out
    assert again.count("already done") == 6
    # held against what it published: the same; then against a copy with one episode flipped
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress", "--compare-to", str(published)]) == 0
    assert "protocol runs' episode outcomes and the teachers' figures are the same" in capsys.readouterr().out
    rows = (published / "runs.csv").read_text().splitlines()
    *head, outcomes = rows[1].split(",")
    flipped = ("." if outcomes[0] == "x" else "x") + outcomes[1:]
    head[-1] = str(flipped.count("x"))
    (published / "runs.csv").write_text("\n".join([rows[0], ",".join([*head, flipped]), *rows[2:]]) + "\n")
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress", "--compare-to", str(published)]) == 1
    assert "1 difference(s):" in capsys.readouterr().out

    # a preset with one more training seed: the data stages stand, the sweep trains only the new students
    import dataclasses

    from harness.errors import ThawError
    from reproduce.app import Reproduction

    def with_reproduce(**changes):
        rep = Reproduction("quick", out)
        rep.cfg = dataclasses.replace(rep.cfg, reproduce=dataclasses.replace(rep.r, **changes),
                                      eval=dataclasses.replace(rep.cfg.eval, seeds=(0,)))
        rep.r = rep.cfg.reproduce
        return rep

    trained = set(out.glob("sweeps/runs/*/train/done.json"))
    lines: list[str] = []
    # (one eval seed and no perturbed stage keep the new students' evaluations few)
    with_reproduce(train_seeds=(0, 1), perturbation=None).run(progress=False, log=lines.append)
    assert sum("already done" in line for line in lines) == 3  # demos, corpus, teachers
    assert any(line.startswith("[4/6] sweep: done before, but its inputs changed") for line in lines)
    # announced for the new students only: the old ones' trainings and seed-0 evaluations are held
    assert json.loads((out / "estimate.json").read_text())["held"] == {"train": 3, "trainings": 6, "eval": 3,
                                                                       "evaluations": 6}
    assert "this folder holds 3 of 6 trainings and 3 of 6 evaluations finished: the sweep runs the rest" in lines
    now = set(out.glob("sweeps/runs/*/train/done.json"))
    assert trained < now and len(now) == 2 * len(trained)  # one new student per arm, the old ones kept
    extended = json.loads((out / "stages.json").read_text())
    assert extended["sweep"]["seconds"] > stages["sweep"]["seconds"]  # the folder's sweep time in all
    assert extended["demos"] == {**stages["demos"], "inputs": extended["demos"]["inputs"]}
    report = (out / "report" / "report.md").read_text()
    assert len(re.findall(r"^\| analysis \|", report, re.M)) == 1  # the analysis run again is one row, both times
    # teachers trained with other settings are not reused, nor retrained over
    with pytest.raises(ThawError, match=r"teachers were trained with other settings .* --fresh"):
        with_reproduce(train_seeds=(0, 1), teacher_steps=21).run(progress=False, log=lines.append)


@pytest.mark.slow
def test_reproduce_killed_during_training_resumes_without_repeating_stages(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "repro"
    cmd = [sys.executable, "-m", "harness.cli", "reproduce", "--quick", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 600
    while time.time() < deadline and not list(out.glob("sweeps/runs/*/train/checkpoints/step_*")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # reproduce, its sweep runner and the training jobs
    proc.wait()
    before = json.loads((out / "stages.json").read_text())
    assert set(before) == {"demos", "corpus", "teachers"}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout[-3000:]
    assert "[1/6] demos: already done" in again.stdout and "[3/6] teachers: already done" in again.stdout
    after = json.loads((out / "stages.json").read_text())
    assert {k: after[k] for k in before} == before  # finished stages were not run again


def test_a_second_reproduction_of_one_folder_is_refused(tmp_path, capsys):
    from filelock import FileLock

    from harness.cli import main
    from harness.locks import lock_path

    out = tmp_path / "repro"
    other = FileLock(str(lock_path(out)), timeout=0)  # a reproduction running in another process
    other.acquire()
    try:
        assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 2
    finally:
        other.release()
    err = capsys.readouterr().err
    assert f"reproduction folder '{out.resolve()}' is being written by another process" in err
    assert not (out / "stages.json").exists()  # nothing ran


def test_train_seeds_run_some_of_the_preset_s_students_and_change_nothing_else(tmp_path):
    import dataclasses

    from reproduce.app import Reproduction

    whole, some = Reproduction("tiny", tmp_path), Reproduction("tiny", tmp_path, train_seeds=(3, 5))
    assert some.r.train_seeds == (3, 5) and len(whole.r.train_seeds) > 2
    assert dataclasses.replace(some.cfg, reproduce=whole.r) == whole.cfg
    assert whole._seeds_note() == "" and some._seeds_note().startswith("training seeds 3, 5 only (--train-seeds; ")


@pytest.mark.parametrize("damage", ['{"demos": {"done": tr', '["demos"]', '{"demos": {"done": "yes", "seconds": 1}}',
                                    '{"demos": {"done": true, "seconds": -1}}', '{"demos": {"done": true}}'])
def test_a_damaged_stage_record_is_one_line(tmp_path, damage):
    from harness.errors import ThawError
    from reproduce.app import Reproduction

    (tmp_path / "stages.json").write_text(damage)
    with pytest.raises(ThawError, match=r"reproduce stage record '.*stages.json' .*damaged") as err:
        Reproduction("quick", tmp_path).run(progress=False, log=lambda line: None)
    assert "\n" not in str(err.value)


def _stand_in_stages(rep, **stages):
    """A Reproduction whose stages are the given functions (the rest do nothing) and whose estimate
    is empty: what is tested is the bookkeeping around the stages, not the stages."""
    for name in ("demos", "corpus_stage", "teachers_stage", "sweep", "perturbed", "analysis"):
        setattr(rep, name, stages.get(name, lambda *a, **k: None))
    rep.estimate = lambda todo, log: {}
    return rep


def test_an_interrupted_stage_keeps_its_time_and_the_resumed_run_adds_to_it(tmp_path):
    import time

    from reproduce.app import Reproduction

    def stopped():
        time.sleep(0.2)
        raise KeyboardInterrupt  # Ctrl-C half way through the corpus

    with pytest.raises(KeyboardInterrupt):
        _stand_in_stages(Reproduction("quick", tmp_path), corpus_stage=stopped).run(progress=False, log=lambda line: None)
    first = json.loads((tmp_path / "stages.json").read_text())
    assert first["demos"]["done"] and not first["corpus"]["done"] and first["corpus"]["seconds"] >= 0.2
    assert set(first) == {"demos", "corpus"}
    lines: list[str] = []  # the folder's claim was released: the resumed run runs
    _stand_in_stages(Reproduction("quick", tmp_path), corpus_stage=lambda: time.sleep(0.1)).run(
        progress=False, log=lines.append)
    assert any(re.match(r"\[2/6\] corpus: resuming \(0\.\d s spent on it before it was stopped", line) for line in lines)
    after = json.loads((tmp_path / "stages.json").read_text())
    assert after["corpus"]["done"] and after["corpus"]["seconds"] >= first["corpus"]["seconds"] + 0.1
    assert after["demos"] == first["demos"] and all(v["done"] for v in after.values())


def _stopped_in_the_corpus(folder, signum, after_s: float):
    """A reproduction in another process whose corpus stage runs a minute, sent `signum` `after_s` into it."""
    import subprocess
    import sys
    import time

    script = f"""
import sys, time
sys.path.insert(0, {str(__import__("pathlib").Path(__file__).parent)!r})
from test_reproduce import _stand_in_stages
from reproduce.app import Reproduction
def long():
    print("corpus started", flush=True)
    time.sleep(60)
rep = _stand_in_stages(Reproduction("quick", {str(folder)!r}), corpus_stage=long)
rep.heartbeat_s = 0.2
rep.run(progress=False)
"""
    started = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    for line in proc.stdout:
        if "corpus started" in line or time.time() > deadline:
            break
    time.sleep(after_s)
    proc.send_signal(signum)
    ran = time.perf_counter() - started  # more than the stage ran: the process's start-up is in it
    _, err = proc.communicate(timeout=60)
    return proc, err, ran


def test_a_sigkilled_stage_keeps_its_time_up_to_the_last_beat(tmp_path):
    import signal

    proc, _, ran = _stopped_in_the_corpus(tmp_path, signal.SIGKILL, 1.5)
    assert proc.returncode == -signal.SIGKILL
    stages = json.loads((tmp_path / "stages.json").read_text())
    # written every 0.2 s while it ran: at most a beat (and a loaded machine's delay) is lost
    assert not stages["corpus"]["done"] and 0.8 <= stages["corpus"]["seconds"] <= ran


def test_sigterm_ends_a_reproduction_in_one_line_with_the_stage_time_kept(tmp_path):
    import signal

    proc, err, _ = _stopped_in_the_corpus(tmp_path, signal.SIGTERM, 0.3)
    assert proc.returncode == 143, err
    # (what robosuite's import prints before it aside) one line, no traceback
    assert err.strip().splitlines()[-1] == "thaw reproduce: terminated (SIGTERM); run it again to resume"
    assert "Traceback" not in err
    stages = json.loads((tmp_path / "stages.json").read_text())
    assert stages["demos"]["done"] and not stages["corpus"]["done"] and stages["corpus"]["seconds"] >= 0.3
