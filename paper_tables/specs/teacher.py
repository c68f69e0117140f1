"""Table VI: teacher ablation on LIBERO (distilled 0.8B student, four-suite mean)."""

from paper_tables.spec import Column, Measured, Row, TableSpec, Text

TEACHERS = ("cosmos3-nano", "fast-wam", "vjepa2-ac")
COLUMNS = (
    Column("", "", numeric=False),
    Column("Cosmos3-Nano (main)", r"\textbf{Cosmos3-Nano}"),
    Column("Fast-WAM (ablation)", r"\textbf{Fast-WAM}"),
    Column("V-JEPA2-AC (ablation)", r"\textbf{V-JEPA2-AC}"),
)


def text_row(name, name_tex, *cells):
    return Row(name, name_tex, tuple(Text(c) if isinstance(c, str) else Text(*c) for c in cells))


ROWS = (
    text_row("family", "family", "omnimodal VLM", "video DiT", ("enc.-predictor", "enc.--predictor")),
    text_row("base", "base", ("Cosmos 3 MoT", "Cosmos~3 MoT"), "Wan2.2-TI2V-5B", "ViT-g/16 + AC"),
    text_row("size", "size", "8B tower (of 16B)", "5B", "1.0B + 0.3B"),
    text_row("read at", "read at", "LM layer 24", "DiT layer 15/30", "predictor norm"),
    text_row("D_t (per view)", r"$D_t$ (per view)", "4096", "3072", "1024"),
    Row("SR_avg (%)", r"$\mathrm{SR}_{\mathrm{avg}}$ (\%)",
        tuple(Measured("avg", (f"align.teacher={t}",), paper=p)
              for t, p in zip(TEACHERS, ((97.9, 0.5), (96.9, 0.8), (96.5, 0.3)), strict=True)),
        rule_before=True, group=r"Distilled $0.8$B student, LIBERO (no distillation: $95.3$)"),
)

TEACHER = TableSpec(
    id="VI",
    label="tab:teachers",
    title="Teacher ablation on LIBERO",
    columns=COLUMNS,
    rows=ROWS,
    colspec="@{}lccc@{}",
    min_runs=4,
    benchmark="libero",
    filters=("tag.study in main,teacher", "align.weight>0", "model.backbone.family=qwen3_5",
             "checkpoint.source!=released"),
    header_tex=(
        r" & \textbf{Cosmos3-Nano} & \textbf{Fast-WAM} & \textbf{V-JEPA2-AC} \\",
        r" & \textbf{(main)} & \textit{(ablation)} & \textit{(ablation)} \\",
    ),
)
