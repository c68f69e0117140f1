"""Table III: real-robot success rate (%) over 30 trials per (policy, task, platform)."""

from paper_tables.spec import Column, Row, TableSpec, Text, Trials

COLUMNS = (
    Column("Policy", r"\textbf{Policy}", numeric=False),
    Column("Params", r"\textbf{Params}", numeric=False),
    Column("Nero Fruit", r"\textbf{Fruit}"),
    Column("Nero Egg", r"\textbf{Egg}"),
    Column("TRIP-Bag Fruit", r"\textbf{Fruit}"),
)
CELLS = (("fruit", "agilex-nero"), ("egg", "agilex-nero"), ("fruit", "trip-bag"))


def row(name, name_tex, policy, params, params_tex, paper, **kw):
    cells = tuple(Trials(policy, task, platform, paper=(p, None)) for (task, platform), p in zip(CELLS, paper,
                                                                                                 strict=True))
    return Row(name, name_tex, (Text(params, params_tex), *cells), **kw)


ROWS = (
    row("pi-style policy", r"$\pi$-style policy", "pi-style-4b", "4B", None, (93.3, 70.0, 53.3)),
    row("QwenGR00T, no distillation", "QwenGR00T, no distillation", "qwengr00t-0.8b", "0.8B", r"\textbf{0.8B}",
        (83.3, 46.7, 40.0), rule_before=True),
    row("Ours", r"\textbf{Ours}", "thaw-0.8b", "0.8B", r"\textbf{0.8B}", (93.3, 60.0, 46.7)),
)

REAL = TableSpec(
    id="III",
    label="tab:real",
    title="Real-robot evaluation, success rate (%) over 30 trials per cell",
    columns=COLUMNS,
    rows=ROWS,
    colspec="@{}lcccc@{}",
    min_runs=30,  # trials per cell
    header_tex=(
        r" & & \multicolumn{2}{c}{\textbf{AgileX Nero} (1-arm)} & \textbf{TRIP-Bag} (2-arm) \\",
        r"\cmidrule(lr){3-4}\cmidrule(lr){5-5}",
    ),
    note="Each cell: success % with k/n and a Wilson 95% interval.",
)
