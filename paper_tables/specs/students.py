"""Table IV: student scale and backbone family on RoboCasa-GR1, single A100 evaluation."""

from paper_tables.spec import Column, Measured, Row, TableSpec, Text

COLUMNS = (
    Column("Student backbone", r"\textbf{Student backbone}", numeric=False),
    Column("Params", r"\textbf{Params}", numeric=False),
    Column("w/o", r"\textbf{w/o}", bold_best=False),
    Column("SR (%)", r"\textbf{SR} (\%)", bold_best=False),
)


def row(name, family, params, without, with_):
    return Row(name, name, (Text(params), Measured("avg", ("align.weight=0",), paper=(without, None)),
                            Measured("avg", ("align.weight>0",), paper=(with_, None),
                                                                     against=1)),
               filters=(f"model.backbone.family={family}",))


ROWS = (
    row("Qwen3.5-VL", "qwen3_5", "0.8B", 50.3, 52.8),
    row("InternVL", "internvl", "1B", 50.9, 53.3),
    row("Qwen3-VL", "qwen3_vl", "4B", 56.8, 58.4),
)

STUDENTS = TableSpec(
    id="IV",
    label="tab:students",
    title="Student scale and backbone family ablation on RoboCasa-GR1",
    columns=COLUMNS,
    rows=ROWS,
    colspec="@{}llcc@{}",
    min_runs=1,  # the paper scores these once on an A100
    benchmark="robocasa-gr1",
    filters=("tag.study=students",),
    note="w/o: the same student trained without the alignment term. Single A100 run in the paper.",
)
