"""Honest replication: eval runs on identical hardware are one replicate in every statistic."""

import random

from results_fixtures import write_eval_run

from analysis.aggregate import run_scores, summarize
from analysis.load import load_results
from analysis.report import Group, recipe_report
from analysis.variance_report import compare_report, variance_report
from harness import results as store


def _store(root, same_hardware: bool, capabilities=("AVX2", "AVX2"), hosts=("laptop", "laptop")):
    """Two arms x 2 train seeds x 2 eval seeds x 2 slots; with `same_hardware` the two slots'
    episodes are identical (what one machine replays) and so are their fingerprints but for the
    kernels torch dispatched to on each slot (`capabilities`)."""
    for variant, weight, k in (("base", 0.0, [10, 20]), ("dist", 0.5, [30, 35])):
        for train_seed in (0, 1):
            cfg = {"align": {"weight": weight}, "train": {"seed": train_seed}}
            for seed in (0, 1):
                for slot, capability, host in zip(("local-a", "local-b"), capabilities, hosts, strict=True):
                    rng = random.Random(f"{variant}{train_seed}{seed}" + ("" if same_hardware else slot))
                    run_id = f"eval-{variant}-{train_seed}-s{seed}-{slot}"
                    counts = [c + 5 * train_seed + 3 * seed for c in k]  # runs differ by seed
                    write_eval_run(root, run_id, cfg, {}, "tabletop-mini", seed, slot, {"tabletop-mini": counts}, 40,
                                   f"ckpt-{variant}-{train_seed}", rng=rng)
                    if same_hardware:  # the fingerprint of one machine, whatever the slot's label
                        folder = root / run_id
                        ev = store.read_eval(folder)
                        device = {"gpu": None, "cpu": "x86", "cpu_capability": capability, "host": host,
                                  "node": host, "torch": "2.13.0"}
                        store.write_eval(root, store.EvalRecord(**{**ev.__dict__, "device": device}))


GROUPS = [Group("baseline", ("align.weight=0",)), Group("distilled", ("align.weight=0.5",))]


def test_identical_fingerprints_collapse_n_std_and_ci(tmp_path):
    _store(tmp_path / "one", same_hardware=True)
    _store(tmp_path / "two", same_hardware=False)
    one, two = load_results(tmp_path / "one"), load_results(tmp_path / "two")
    raw = load_results(tmp_path / "one", collapse=False)
    assert len(raw.evals) == 16 and len(one.evals) == 8 and len(two.evals) == 16
    kept = raw.episodes[raw.episodes["run_id"].isin(one.evals["run_id"])]
    assert set(one.episodes["run_id"]) == set(one.evals["run_id"]) and len(one.episodes) == len(kept) < len(raw.episodes)
    assert set(one.evals["device_slot"]) == {"local-a+local-b"} and not two.notes
    # the collapsed runs' episodes go with them: each replicate's episodes once
    assert "16 eval runs on identical hardware" in one.notes[0] and "count as 8 replicates" in one.notes[0]
    def baseline_summary(res):
        base = res.evals[res.evals["align.weight"] == 0]
        return summarize(run_scores(res.episodes[res.episodes["run_id"].isin(base["run_id"])], base)["avg"])

    s_one, s_raw = baseline_summary(one), baseline_summary(raw)
    assert (s_one.n, s_raw.n) == (4, 8) and s_one.mean == s_raw.mean
    assert s_one.std > s_raw.std  # the duplicate runs had shrunk the std
    # the paired CI counts each matched episode once
    rep = compare_report(one, "ckpt-base-0", "ckpt-dist-0")
    assert "2 seed x device pairs" in rep and "160 matched episodes" in rep and rep.startswith("note: ")
    rep_two = compare_report(two, "ckpt-base-0", "ckpt-dist-0")
    assert "4 seed x device pairs" in rep_two and "320 matched episodes" in rep_two
    # no device component is reported where none was measured; distinct hardware keeps it
    assert "device component is not measured" in variance_report(one, "ckpt-base-0")
    assert "seeds x 2 device slots" in variance_report(two, "ckpt-base-0")
    md = recipe_report(one, GROUPS, "t").markdown(tmp_path)
    assert "| baseline | " in md and "| 4 | 1 |" in md and "Replication: 16 eval runs" in md


def test_one_cpu_model_on_other_kernels_is_other_hardware(tmp_path):
    # the same CPU name with torch's AVX2 kernels on one slot and its baseline kernels on the other
    # (ATEN_CPU_CAPABILITY=default) can round differently: both slots stay replicates
    _store(tmp_path, same_hardware=True, capabilities=("AVX2", "DEFAULT"))
    res = load_results(tmp_path)
    assert len(res.evals) == 16 and not res.notes


def test_shard_slices_beside_their_merged_run_are_not_runs(tmp_path):
    import shutil

    _store(tmp_path, same_hardware=False)
    base = "eval-base-0-s0-local-a"
    for i in range(2):  # the slices a sharded evaluation leaves beside the run it merged into
        shutil.copytree(tmp_path / base, tmp_path / f"{base}-shard{i}of2")
        run = store.read_run(tmp_path / f"{base}-shard{i}of2")
        store.write_run(tmp_path, store.RunRecord(**{**run.__dict__, "run_id": f"{base}-shard{i}of2"}))
    res = load_results(tmp_path)
    assert len(res.evals) == 16 and not res.evals["run_id"].str.contains("-shard").any()


def test_two_identical_machines_under_other_names_are_one_replicate(tmp_path):
    # where a run ran (host, node) is not what it ran on: identical machines replay the same episodes
    _store(tmp_path, same_hardware=True, hosts=("node-1", "node-2"))
    res = load_results(tmp_path)
    assert len(res.evals) == 8 and "count as 8 replicates" in res.notes[0]


def test_method_comparison_over_training_seeds_and_scene_counts(tmp_path):
    _store(tmp_path, same_hardware=False)
    res = load_results(tmp_path)
    rep = compare_report(res, "align.weight=0", "align.weight=0.5")
    method, checkpoints = [line for line in rep.splitlines() if " - align.weight=0: " in line]
    assert "method CI" in method and "2 training seeds, then matched episodes" in method
    assert "these checkpoints;" in checkpoints and "80 distinct scenes" in checkpoints
    assert "training seed" in rep and "seed x scene" in rep  # each arm's outcome split
    one = compare_report(res, "ckpt-base-0", "ckpt-dist-0")
    assert "method CI" not in one and "these checkpoints only: one training seed" in one
    v = variance_report(res, "ckpt-base-0")
    assert "80 distinct scenes (initial states) behind 320 episodes in 4 runs" in v and "policy noise" in v
    md = recipe_report(res, GROUPS, "t").markdown(tmp_path)
    assert "method CI" in md and "over 2 training seeds" in md and "| scenes |" in md
