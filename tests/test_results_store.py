"""harness.results: atomic records, torn-line tolerance, clear errors; analysis.load frames."""

import json

import pytest

from analysis.load import load_results
from harness import results as store
from harness.errors import ThawError


def _episode(i, ok=True, suite="s", task="t"):
    return {"task": task, "suite": suite, "episode": i, "seed": 100 + i, "success": ok, "steps": 10,
            "return": None, "wall_s": 0.5}


def _eval_run(root, run_id="eval-a", episodes=None, complete=True):
    store.write_run(root, store.RunRecord(run_id, "eval", config={"align": {"weight": 0.5}, "model": {"views": ["a", "b"]}},
                                          tags={"study": "main"}, checkpoint={"id": "c1"}))
    store.write_eval(root, store.EvalRecord(run_id, "c1", "libero", 0, "a100", device={"gpu": "A100"},
                                            complete=complete), episodes)


def test_round_trip_and_frames(tmp_path):
    _eval_run(tmp_path, episodes=[_episode(0), _episode(1, False)])
    store.write_run(tmp_path, store.RunRecord("train-a", "train", config={"train": {"steps": 5}}))
    res = load_results(tmp_path)
    assert sorted(res.runs["kind"]) == ["eval", "train"]
    ev = res.evals.iloc[0]
    assert ev["align.weight"] == 0.5 and ev["tag.study"] == "main" and ev["device.gpu"] == "A100"
    assert ev["model.views"] == ("a", "b") and ev["checkpoint.source"] == "trained"
    assert list(res.episodes["success"]) == [True, False]
    assert not list(tmp_path.glob("**/*.tmp"))  # atomic writes leave no temp files


def test_appended_episodes_survive_a_torn_last_line(tmp_path):
    _eval_run(tmp_path, episodes=[])
    store.append_episodes(tmp_path, "eval-a", [_episode(0), _episode(1)])
    path = tmp_path / "eval-a" / store.EPISODES_FILE
    with open(path, "a") as f:
        f.write('{"task": "t", "suite"')  # the process died mid-write
    assert [e["episode"] for e in store.read_episodes(tmp_path / "eval-a")] == [0, 1]
    # a re-run shard repeating an episode does not count it twice
    store.append_episodes(tmp_path, "eval-a", [_episode(1, ok=False)])
    path.write_text(path.read_text().replace('{"task": "t", "suite"', ""))
    eps = store.read_episodes(tmp_path / "eval-a")
    assert len(eps) == 2 and eps[-1]["success"] is False


def test_incomplete_eval_is_left_out(tmp_path):
    _eval_run(tmp_path, episodes=[_episode(0)], complete=False)
    assert load_results(tmp_path).evals.empty
    assert len(load_results(tmp_path, include_incomplete=True).evals) == 1


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(kind="test"), "kind must be one of train, eval"),
    (lambda d: d.pop("run_id"), "missing field"),
    (lambda d: d.update(colour="red"), "unknown field 'colour'"),
])
def test_bad_run_json_names_file_and_field(tmp_path, mutate, message):
    """A record written by hand or by another tool (no digests): each field is checked."""
    _eval_run(tmp_path, episodes=[])
    (tmp_path / "eval-a" / "digests.json").unlink()
    path = tmp_path / "eval-a" / store.RUN_FILE
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    with pytest.raises(ThawError, match=message) as err:
        load_results(tmp_path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_bad_episode_row_is_refused_with_its_line(tmp_path):
    # a running evaluation's file (a finished one is also checked against its digest: see below)
    _eval_run(tmp_path, episodes=[_episode(0)], complete=False)
    path = tmp_path / "eval-a" / store.EPISODES_FILE
    path.write_text(path.read_text() + json.dumps({**_episode(1), "success": "yes"}) + "\n")
    with pytest.raises(ThawError, match=r"episodes.jsonl:2: episode field 'success'"):
        load_results(tmp_path, include_incomplete=True)
    with pytest.raises(ThawError, match="episode is missing 'steps'"):
        store.write_eval(tmp_path, store.EvalRecord("eval-b", "c", "libero", 0, "a"), [{"task": "t", "suite": "s",
                                                                                         "episode": 0, "seed": 0,
                                                                                         "success": True}])


def test_a_finished_record_missing_episodes_is_refused_or_incomplete(tmp_path):
    """A line lost from a finished episode file is refused (its digest); one whose count disagrees with
    its spec (a record without digests) is read as incomplete, never as a smaller complete result."""
    _eval_run(tmp_path, episodes=[_episode(i) for i in range(3)])
    path = tmp_path / "eval-a" / store.EPISODES_FILE
    kept = path.read_text().splitlines(keepends=True)[:2]
    path.write_text("".join(kept))
    with pytest.raises(ThawError, match=r"episodes\.jsonl' is \d+ bytes, but \d+ were written") as err:
        load_results(tmp_path)
    assert "\n" not in str(err.value)
    (tmp_path / "eval-a" / "digests.json").unlink()
    (tmp_path / "eval-a" / store.SPEC_FILE).write_text(json.dumps({"tasks": ["t"], "episodes_per_task": 3}))
    assert not store.read_eval(tmp_path / "eval-a").complete
    assert load_results(tmp_path).evals.empty
    path.write_text("".join(kept) + json.dumps(_episode(2)) + "\n")  # all three: complete again
    assert store.read_eval(tmp_path / "eval-a").complete and len(load_results(tmp_path).evals) == 1


def test_missing_root_is_one_line(tmp_path):
    with pytest.raises(ThawError, match="is not a folder"):
        load_results(tmp_path / "nope")


def test_record_files_are_digested_and_an_edit_is_refused(tmp_path):
    """run.json, eval.json, eval_spec.json and a membership are listed in the run's digests.json as they
    are written: a later edit (a seed, a config key, the spec's count) is one line naming the file."""
    _eval_run(tmp_path, episodes=[_episode(0), _episode(1)])
    store.write_spec(tmp_path, "eval-a", {"tasks": ["t"], "episodes_per_task": 2})
    store.add_membership(tmp_path / "eval-a", {"study": "students"})
    listed = json.loads((tmp_path / "eval-a" / "digests.json").read_text())["files"]
    assert {"run.json", "eval.json", "eval_spec.json", "episodes.jsonl"} <= set(listed)
    assert any(k.startswith("memberships/") for k in listed) and not any("previous" in e for e in listed.values())
    assert len(load_results(tmp_path).evals) == 1
    for name, edit in [("eval.json", lambda r: r.update(eval_seed=7)),
                       ("run.json", lambda r: r["config"]["align"].update(weight=0.0)),
                       ("eval_spec.json", lambda r: r.update(episodes_per_task=1))]:
        path = tmp_path / "eval-a" / name
        original = path.read_text()
        data = json.loads(original)
        edit(data)
        path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
        with pytest.raises(ThawError, match=rf"'{path}' (is \d+ bytes, but|does not match the digest)") as err:
            load_results(tmp_path)
        assert "\n" not in str(err.value)
        path.write_text(original)
        assert len(load_results(tmp_path).evals) == 1


@pytest.mark.parametrize("kill_at", ["before the file", "before the manifest"])
def test_a_record_rewrite_killed_midway_reads_as_one_of_its_versions(tmp_path, monkeypatch, kill_at):
    """Marking a record complete rewrites eval.json in place: the manifest lists the new digest beside
    the old one first, so a kill before or after the file is replaced leaves a readable record (the
    unfinished one, or the finished one), and finishing again settles it."""
    from harness import io

    _eval_run(tmp_path, complete=False)
    real, replaced = io.atomic_write_text, []

    def killed(path, text):
        if kill_at == "before the file" and str(path).endswith("eval.json"):
            raise KeyboardInterrupt
        if kill_at == "before the manifest" and str(path).endswith("digests.json") and replaced:
            raise KeyboardInterrupt
        replaced.extend([path] if str(path).endswith("eval.json") else [])
        return real(path, text)

    monkeypatch.setattr(io, "atomic_write_text", killed)
    with pytest.raises(KeyboardInterrupt):
        _eval_run(tmp_path, episodes=[_episode(0)])
    monkeypatch.setattr(io, "atomic_write_text", real)
    assert store.read_eval(tmp_path / "eval-a").complete is (kill_at == "before the manifest")
    _eval_run(tmp_path, episodes=[_episode(0)])
    listed = json.loads((tmp_path / "eval-a" / "digests.json").read_text())["files"]
    assert "previous" not in listed["eval.json"] and store.read_eval(tmp_path / "eval-a").complete


def _file_memberships(folder, who):
    for i in range(15):
        store.add_membership(folder, {"sweep": f"{who}-{i}"})


def test_memberships_filed_by_two_processes_at_once_are_all_listed(tmp_path):
    """Two sweeps' aggregates filing memberships of one evaluation at the same time: every file they write
    is in the run's manifest afterwards (its writers take turns), so none is read unverified."""
    import multiprocessing as mp

    _eval_run(tmp_path, episodes=[_episode(0)])
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_file_memberships, args=(tmp_path / "eval-a", who)) for who in ("a", "b")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    listed = json.loads((tmp_path / "eval-a" / "digests.json").read_text())["files"]
    assert len([k for k in listed if k.startswith("memberships/")]) == 30
    assert len(store.memberships(tmp_path / "eval-a")) == 30
