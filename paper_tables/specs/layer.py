"""Table V: which student layer to align (0.8B student, quarter schedule, RoboCasa-GR1)."""

from paper_tables.spec import Column, Measured, Row, TableSpec, Text

COLUMNS = (
    Column("Aligned layer", r"\textbf{Aligned layer}", numeric=False),
    Column("Depth", r"\textbf{Depth}", numeric=False),
    Column("SR (%)", r"\textbf{SR} (\%)"),
)


def row(name, depth, depth_tex, layers, sr):
    # a layer may be configured by index (8) or by depth fraction ("1/3"); both select the row
    return Row(name, name, (Text(depth, depth_tex), Measured("avg", paper=(sr, None))),
               filters=(f"align.layer in {layers}",))


ROWS = (
    row("L8", "1/3", "$1/3$", "8,1/3", 47.5),
    row("L12", "1/2", "$1/2$", "12,1/2", 49.4),
    row("L16", "2/3", "$2/3$", "16,2/3", 45.9),
    row("L24 (final)", "full", None, "24,final", 49.8),
)

LAYER = TableSpec(
    id="V",
    label="tab:taplayer",
    title="Student layer ablation on RoboCasa-GR1 (quarter schedule)",
    columns=COLUMNS,
    rows=ROWS,
    colspec="@{}llc@{}",
    min_runs=1,
    benchmark="robocasa-gr1",
    filters=("tag.study=layer", "align.weight>0", "model.backbone.family=qwen3_5"),
    note="Quarter of the full schedule, evaluated once on an A100 in the paper.",
)
