import re

from eval_fixtures import save_tiny_policy

from harness.cli import main


def test_latency_bench_prints_both_variants_and_ratio(capsys):
    assert main(["bench", "latency", "--preset", "tiny", "--iters", "3", "--warmup", "1"]) == 0
    out = capsys.readouterr().out
    rows = {m.group(1): float(m.group(2)) for m in re.finditer(r"^(baseline|distilled)\s+[\d,]+\s+([\d.]+)", out, re.M)}
    assert set(rows) == {"baseline", "distilled"} and all(v > 0 for v in rows.values())
    ratio = re.search(r"distilled/baseline: latency ([\d.]+), memory ([\d.]+), params ([\d.]+)", out)
    assert ratio and ratio.group(3) == "1.00"
    assert "peak GiB" in out


def test_latency_bench_peak_memory_is_the_kernel_high_water_mark_in_gib():
    """ru_maxrss is KiB on Linux: the figure must agree with /proc's VmHWM (kB), not be KiB / 10^6."""
    from harness.models.bench import _peak_rss_gib

    with open("/proc/self/status") as f:
        hwm_kib = int(next(line for line in f if line.startswith("VmHWM:")).split()[1])
    assert abs(_peak_rss_gib() - hwm_kib / 2**20) <= 0.01 * hwm_kib / 2**20


def test_eval_bench_prints_the_physical_limit_beside_the_measured_rate(tmp_path, capsys):
    save_tiny_policy(tmp_path / "policy")
    assert main(["bench", "eval", str(tmp_path / "policy"), "eval.tasks=[lift]", "eval.episodes_per_task=1",
                 "eval.max_steps=8", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"one core, lift: physics-only \d+ steps/s \| renders per view: agentview \d+/s, wrist \d+/s", out)
    assert re.search(r"one core, policy: \d+ obs/s at batch 1", out)
    row = re.search(r"^\s+1\s+1\s+[\d.]+\s+([\d.]+)\s+1\.00x\s+[\d.]+\s+([\d.]+)\s+(\d+)%\s+(\d+)%$", out, re.M)
    assert row, out
    measured, ideal, whole, inside = float(row[1]), float(row[2]), int(row[3]), int(row[4])
    assert ideal > measured > 0 and 0 < whole <= inside
