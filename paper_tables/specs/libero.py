"""Table I: LIBERO, per-suite success rate (%), four-run means for our rows."""

from harness.benchmarks.records import get
from paper_tables.spec import Column, Measured, Quoted, Row, TableSpec, Text

SUITES = get("libero").columns  # Spat., Obj., Goal, Long: the suites in the paper's column order
COLUMNS = (
    Column("Method", r"\textbf{Method}", numeric=False),
    Column("Size", r"\textbf{Size}", numeric=False),
    Column("Spat.", r"\textbf{Spat.}"),
    Column("Obj.", r"\textbf{Obj.}"),
    Column("Goal", r"\textbf{Goal}"),
    Column("Long", r"\textbf{Long}"),
    Column("Avg.", r"\textbf{Avg.}"),
)


def quoted(name, name_tex, cite, size, *values, **kw):
    return Row(name, name_tex, (Text(size), *(Quoted(v) for v in values)), cite=cite, **kw)


def measured(*paper):
    """Our 0.8B row: the four suites and the average, each with the paper's (mean, std)."""
    return (Text("0.8B"), *(Measured(m, paper=p) for m, p in zip((*SUITES, "avg"), paper, strict=True)))


_ = None
ROWS = (
    quoted("OpenVLA", "OpenVLA", "kim2025openvla", "7B", 84.7, 88.4, 79.2, 53.7, 76.5,
           group="VLA policies"),
    quoted("Seer", "Seer", "tian2025seer", "0.57B", _, _, _, 78.7, 78.7),
    quoted("pi0-FAST", r"$\pi_0$-FAST", "pertsch2025fast", "3B", 96.4, 96.8, 88.6, 60.2, 85.5),
    quoted("SmolVLA", "SmolVLA", "shukor2025smolvla", "2.2B", 93.0, 94.0, 91.0, 77.0, 88.8),
    quoted("GR00T N1", r"GR00T~N1", "gr00t", "2B", 94.4, 97.6, 93.0, 90.6, 93.9),
    quoted("pi0", r"$\pi_0$", "black2025pi0", "3B", 96.8, 98.8, 95.8, 85.2, 94.2),
    quoted("pi0.5-KI", r"$\pi_{0.5}$-KI", "driess2026knowledge", "3B", 98.0, 97.8, 95.6, 85.8, 94.3),
    quoted("OpenVLA-OFT", "OpenVLA-OFT", "kim2025openvlaoft", "7B", 97.6, 98.4, 97.9, 94.5, 97.1),
    quoted("S2-VLA", r"S$^2$-VLA", "s2vla", "2B", 98.4, 99.6, 98.4, 96.4, 98.2),
    quoted("Abot-M0", "Abot-M0", "abotm0", "4B", _, _, _, _, 98.6),
    quoted("Qwen-RobotManip", "Qwen-RobotManip", "qwenrobotmanip", "4B", _, _, _, _, 99.2),
    quoted("WorldVLA", "WorldVLA", "cen2025worldvla", "7B", 87.6, 99.2, 83.4, 60.0, 81.8,
           rule_before=True, group="World-model policies"),
    quoted("Fast-WAM", "Fast-WAM", "fastwam2026", "6B", 98.2, 100.0, 97.0, 95.2, 97.6),
    quoted("LingBot-VA", "LingBot-VA", "li2026lingbot", "5.3B", 98.5, 99.6, 97.2, 98.5, 98.5),
    quoted("Light-WAM", "Light-WAM", "lightwam", "2B", 98.2, 99.6, 97.8, 93.0, 97.2),
    quoted("Cosmos3-Nano", "Cosmos3-Nano", "cosmos3", "16B", _, _, _, 97.6, _),
    quoted("Being-H0.7", "Being-H0.7", "beingh07", "--", _, _, _, _, 99.2),
    Row("QwenGR00T, no distillation", "QwenGR00T, no distillation",
        measured((96.6, 0.9), (96.4, 1.1), (95.6, 0.8), (92.6, 1.4), (95.3, 0.7)),
        cite="starvla2026", filters=("align.weight=0",), rule_before=True, group="Ours"),
    Row("Ours", r"\textbf{Ours}",
        measured((99.3, 0.6), (99.2, 0.7), (99.4, 0.5), (93.8, 1.1), (97.9, 0.5)),
        filters=("align.weight>0", "align.teacher=cosmos3-nano"), against="QwenGR00T, no distillation"),
)

LIBERO = TableSpec(
    id="I",
    label="tab:libero",
    title="LIBERO, per-suite success rate (%)",
    columns=COLUMNS,
    rows=ROWS,
    colspec="@{}llrrrrr@{}",
    min_runs=4,
    benchmark="libero",
    filters=("tag.study=main", "model.backbone.family=qwen3_5", "checkpoint.source!=released"),
    note="Baselines quoted from their papers; our rows: mean and std (ddof=1) over the four protocol runs.",
)
