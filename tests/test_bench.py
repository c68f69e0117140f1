import re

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
