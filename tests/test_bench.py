import re

from harness.cli import main


def test_latency_bench_prints_both_variants_and_ratio(capsys):
    assert main(["bench", "latency", "--preset", "tiny", "--iters", "3", "--warmup", "1"]) == 0
    out = capsys.readouterr().out
    rows = {m.group(1): float(m.group(2)) for m in re.finditer(r"^(baseline|distilled)\s+[\d,]+\s+([\d.]+)", out, re.M)}
    assert set(rows) == {"baseline", "distilled"} and all(v > 0 for v in rows.values())
    ratio = re.search(r"distilled/baseline: latency ([\d.]+), memory ([\d.]+), params ([\d.]+)", out)
    assert ratio and ratio.group(3) == "1.00"
