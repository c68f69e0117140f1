import re

import pytest
from eval_fixtures import save_tiny_policy

from harness.cli import main


@pytest.mark.slow  # 15-20 s: two policies timed; .ci/run runs it in its slow group
def test_latency_bench_prints_both_variants_ratio_and_kernel_path(tmp_path, capsys):
    """Tiny Qwen3.5 on CPU: no flash-linear-attention / causal-conv1d, so transformers' fallbacks ran."""
    import json

    out_json = tmp_path / "latency.json"
    assert main(["bench", "latency", "--preset", "tiny-qwen35", "--iters", "3", "--warmup", "1",
                 "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    rows = {m.group(1): float(m.group(2)) for m in re.finditer(r"^(baseline|distilled)\s+[\d,]+\s+([\d.]+)", out, re.M)}
    assert set(rows) == {"baseline", "distilled"} and all(v > 0 for v in rows.values())
    ratio = re.search(r"distilled/baseline: latency ([\d.]+), memory ([\d.]+), params ([\d.]+)", out)
    assert ratio and ratio.group(3) == "1.00"
    assert "peak GiB" in out
    line = next(x for x in out.splitlines() if x.startswith("kernels: "))
    assert "attention: sdpa" in line
    assert "chunk_gated_delta_rule: torch reference (flash-linear-attention not installed)" in line
    assert "causal_conv1d: torch reference (causal-conv1d not installed)" in line
    record = json.loads(out_json.read_text())
    assert [v["variant"] for v in record["variants"]] == ["baseline", "distilled"]
    for variant in record["variants"]:
        assert variant["kernels"]["chunk_gated_delta_rule"].startswith("torch reference")
        assert variant["kernels"]["attention"] == "sdpa"


def test_latency_bench_peak_memory_is_the_kernel_high_water_mark_in_gib():
    """ru_maxrss is KiB on Linux: the figure must agree with /proc's VmHWM (kB), not be KiB / 10^6."""
    from harness.models.timing import _peak_rss_gib

    with open("/proc/self/status") as f:
        hwm_kib = int(next(line for line in f if line.startswith("VmHWM:")).split()[1])
    assert abs(_peak_rss_gib() - hwm_kib / 2**20) <= 0.01 * hwm_kib / 2**20


@pytest.mark.slow  # 20-25 s: evaluations at 1 and 2 workers and the limits; .ci/run runs it in its slow group
def test_eval_bench_prints_the_physical_limit_beside_the_measured_rate(tmp_path, capsys):
    save_tiny_policy(tmp_path / "policy")
    assert main(["bench", "eval", str(tmp_path / "policy"), "eval.tasks=[lift]", "eval.episodes_per_task=2",
                 "eval.max_steps=8", "--workers", "1", "--slots", "1", "2"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"one core, lift: physics-only \d+ steps/s \| renders per view: agentview \d+/s, wrist \d+/s", out)
    assert re.search(r"one core, policy: \d+ obs/s at batch 1, \d+ obs/s at batch 2", out)
    # workers, slots, episodes, seconds, start-up s, before s, after s, env builds, idle start-up/episodes,
    # episodes/min, vs first, mean batch, ideal/min, of ideal, run speed (env/policy), stolen, ideal at it,
    # of that, in episodes; one env per slot for the one task
    for slots in (1, 2):
        row = re.search(rf"^\s+1\s+{slots}\s+2\s+[\d.]+\s+\S+\s+[\d.]+\s+[\d.]+\s+{slots}\s+(\d+)%/(\d+)%\s+([\d.]+)\s+1\.00x\s+[\d.]+\s+([\d.]+)\s+\d+%\s+"
                        r"([\d.]+)/([\d.]+)\s+\d+%\s+([\d.]+)\s+(\d+)%\s+(\d+)%$", out, re.M)
        assert row, out
        idle_startup, idle_episodes = int(row[1]), int(row[2])
        measured, ideal, at_speed = float(row[3]), float(row[4]), float(row[7])
        env_speed, policy_speed, whole, inside = float(row[5]), float(row[6]), int(row[8]), int(row[9])
        # the machine's idle time was read: one worker and the policy taking turns, one episode in
        # flight, keep at most one core of two (or more) busy
        assert 0 <= idle_startup <= 100 and (idle_episodes >= 25 if slots == 1 else 0 <= idle_episodes <= 100), out
        # the run's own CPU seconds were counted: a speed of exactly 1.00 would mean none were
        assert env_speed > 0 and policy_speed > 0 and (env_speed, policy_speed) != (1.0, 1.0), out
        assert ideal > measured > 0 and at_speed > measured and 0 < whole <= inside


def test_rounds_compare_rows_within_each_round():
    """A machine twice as fast in the second round: each round's ratio is 2x, whatever the drift."""
    from harness.eval.timing import median_rounds

    def run(rate, tag):
        return {"episodes_per_min": rate, "tag": tag}

    rows = median_rounds({(2, 1): [run(10.0, "a"), run(20.0, "b"), run(12.0, "c")],
                          (2, 2): [run(20.0, "a"), run(40.0, "b"), run(21.0, "c")]}, 1)
    one, two = rows
    assert one["vs_first"] == 1.0 and one["tag"] == "c" and one["rounds"] == [10.0, 20.0, 12.0]
    assert two["vs_first"] == 2.0 and two["vs_first_range"] == (1.75, 2.0) and two["tag"] == "c"


def test_ideal_rate_counts_the_policy_process_only_when_workers_do_not_wait_for_it():
    from harness.sim.limits import ideal_per_minute

    # 3 s of env work and 1 s of policy work per episode
    assert ideal_per_minute(3.0, 1, cores=2, policy_seconds=1.0) == 60 / 4  # one after the other
    assert ideal_per_minute(3.0, 2, cores=2, policy_seconds=1.0) == 60 * 2 / 4
    # a worker stepping other episodes meanwhile: the policy runs on the second core, the env work
    # of one worker on its one core bounds the rate
    assert ideal_per_minute(3.0, 1, cores=2, policy_seconds=1.0, overlapped=True) == 60 / 3
    # two workers on two cores: all four core-seconds share the two cores either way
    assert ideal_per_minute(3.0, 2, cores=2, policy_seconds=1.0, overlapped=True) == 60 * 2 / 4
    assert ideal_per_minute(3.0, 2, cores=4, policy_seconds=1.0, overlapped=True) == 60 * 2 / 3
    # workers that wait for their chunks wait at least for a batch-1 call, however cheap batching is
    assert ideal_per_minute(3.0, 2, cores=2, policy_seconds=0.5, policy_wait_seconds=1.0) == 60 * 2 / 4
    # more workers than cores: the cores bound, at the batched price
    assert ideal_per_minute(3.0, 4, cores=2, policy_seconds=0.5, policy_wait_seconds=1.0) == 60 * 2 / 3.5


def test_kernel_observer_credits_the_package_whose_code_ran(tmp_path, monkeypatch):
    """Where the fused package runs (CUDA), its own code is what the observer sees: a stand-in `fla` here."""
    import importlib
    import sys
    from types import SimpleNamespace

    from torch import nn

    from harness.models.kernels import observe_kernels

    (tmp_path / "fla").mkdir()
    (tmp_path / "fla" / "__init__.py").write_text("def chunk_gated_delta_rule(x):\n    return x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    hf_config = SimpleNamespace(text_config=SimpleNamespace(layer_types=["linear_attention"], _attn_implementation="sdpa"))
    fla = importlib.import_module("fla")
    try:
        report = observe_kernels(nn.Linear(2, 2), hf_config, lambda: fla.chunk_gated_delta_rule(1))
    finally:  # no later import (transformers' kernel lookup) may find the stand-in
        sys.modules.pop("fla", None)
    assert report == {"attention": "sdpa", "chunk_gated_delta_rule": "flash-linear-attention",
                      "causal_conv1d": "not called (a hub kernel, or no linear-attention layer ran)"}


@pytest.mark.slow  # 15-20 s: an env build for the steps/s, one demo generated, the limits measured alone
def test_data_bench_prints_demos_per_minute_beside_the_limit_and_the_cores_idle_and_stolen(capsys):
    assert main(["data", "bench", "--tasks", "lift", "--steps", "5", "--episodes", "1", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^env steps/s \(tabletop-mini, cameras at \d+px\)\s+lift\s+[\d.]+$", out, re.M), out
    row = re.search(r"^generate 1 demos with 1 worker\(s\): [\d.]+ s, ([\d.]+) demos/min \(1\.00x the first\); "
                    r"cores idle (\d+)%, stolen (\d+)% \| ideal ([\d.]+) demos/min: (\d+)% of it", out, re.M)
    assert row, out
    rate, idle, stolen, ideal = float(row[1]), int(row[2]), int(row[3]), float(row[4])
    # one worker on two or more cores leaves at least one of them mostly idle: the counters were read
    assert ideal > rate > 0 and idle >= 25 and 0 <= stolen <= 100, out
