"""Table II: RoboCasa-GR1, mean of the 24 per-environment success rates."""

from paper_tables.spec import Column, Measured, Quoted, Row, TableSpec, Text

COLUMNS = (
    Column("Method", r"\textbf{Method}", numeric=False),
    Column("Size", r"\textbf{Size}", numeric=False),
    Column("SR (%)", r"\textbf{SR (\%)}"),
)


def quoted(name, name_tex, cite, size, sr, size_tex=None):
    return Row(name, name_tex, (Text(size, size_tex), Quoted(sr)), cite=cite)


ROWS = (
    quoted("QwenFAST", "QwenFAST", "starvla2026", "4B", 39.0),
    quoted("QwenPI", "QwenPI", "starvla2026", "4B", 43.9),
    quoted("Isaac-GR00T N1.6", r"Isaac-GR00T~N1.6", "gr00t", "3B", 47.6),
    quoted("Isaac-GR00T N1.5", r"Isaac-GR00T~N1.5", "gr00t", "3B", 48.2),
    quoted("QwenOFT", "QwenOFT", "starvla2026", "4B", 48.8),
    quoted("VP-VLA", "VP-VLA", "vpvla", "4B", 53.8),
    quoted("TwinBrainVLA", "TwinBrainVLA", "twinbrainvla", "2x4B", 54.6, size_tex=r"2$\times$4B"),
    # the dagger row: the released 4B checkpoint re-evaluated by us under the four-run protocol
    Row("QwenGR00T (re-evaluated)", r"QwenGR00T$^\dagger$", (Text("4B"), Measured("avg", paper=(54.8, 2.0))),
        cite="starvla2026", filters=("checkpoint.source=released", "model.backbone.family=qwen3_vl")),
    quoted("ABot-M0", "ABot-M0", "abotm0", "4B", 58.3),
    quoted("PhysBrain", "PhysBrain", "physbrain", "4B", 64.5),
    quoted("ACE-Ego-0", "ACE-Ego-0", "aceego0", "4B", 72.8),
    Row("QwenGR00T, no distillation", "QwenGR00T, no distillation",
        (Text("0.8B"), Measured("avg", paper=(48.2, 2.1))), cite="starvla2026", rule_before=True,
        filters=("checkpoint.source!=released", "model.backbone.family=qwen3_5", "align.weight=0")),
    Row("Ours", r"\textbf{Ours}", (Text("0.8B"), Measured("avg", paper=(50.5, 2.3))),
        filters=("checkpoint.source!=released", "model.backbone.family=qwen3_5", "align.weight>0",
                 "align.teacher=cosmos3-nano"), against="QwenGR00T, no distillation"),
)

GR1 = TableSpec(
    id="II",
    label="tab:gr1",
    title="RoboCasa-GR1, 24 environments",
    columns=COLUMNS,
    rows=ROWS,
    colspec="@{}lcc@{}",
    min_runs=4,
    benchmark="robocasa-gr1",
    filters=("tag.study=main",),
    note="SR: mean of per-environment success rates; our rows: mean and std (ddof=1) over four protocol runs.",
)
