"""Golden: a store whose runs reproduce the paper renders Tables I and II with the paper's numbers,
and every quoted cell (method, citation key, size, values) matches the paper's .tex."""

import re
from pathlib import Path

import pytest
from results_fixtures import build_paper_store

from analysis.load import load_results
from paper_tables import render
from paper_tables.fill import fill, scores_for
from paper_tables.specs import TABLES

# the paper the tables are checked against, kept in the repository so the test never skips
PAPER = Path(__file__).resolve().parents[1] / "docs" / "paper" / "thaw-vla.tex"


def tabular_rows(tex: str, label: str | None = None) -> list[list[str]]:
    """Cells of each data row of the (first) tabular after `\\label{label}`, bold removed."""
    start = tex.index(rf"\label{{{label}}}") if label else 0
    body = tex[tex.index(r"\begin{tabular}", start):tex.index(r"\end{tabular}", start)]
    body = body.split(r"\midrule", 1)[1]  # past the header
    rows = []
    for line in body.split(r"\\"):
        line = re.sub(r"\\(midrule|bottomrule|cmidrule\(lr\)\{[^}]*\})", "", line).strip()
        if not line or line.startswith(r"\multicolumn"):
            continue
        cells = [re.sub(r"\s+", " ", c).strip() for c in line.split("&")]
        rows.append([_unbold(c) for c in cells])
    return rows


def _unbold(cell: str) -> str:
    while r"\textbf{" in cell:  # \textbf{x} -> x, nested braces not needed in these tables
        cell = re.sub(r"\\textbf\{([^{}]*)\}", r"\1", cell)
    return cell


@pytest.fixture(scope="module")
def paper_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper-store")
    build_paper_store(root)
    res = load_results(root)
    return res, scores_for(res)


@pytest.mark.parametrize("table", ["I", "II"])
def test_rendered_table_equals_the_paper_cell_for_cell(paper_store, table):
    res, scores = paper_store
    spec = TABLES[table]
    ours = tabular_rows(render.latex(fill(spec, res, scores)))
    paper = tabular_rows(PAPER.read_text(), spec.label)
    assert len(ours) == len(paper) == len(spec.rows)
    for mine, theirs in zip(ours, paper, strict=True):
        assert mine == theirs


def test_our_cells_have_four_runs_and_the_papers_values(paper_store):
    res, scores = paper_store
    checked = 0
    for table in ("I", "II", "VI"):
        ft = fill(TABLES[table], res, scores)
        for cells in ft.cells:
            for c in cells:
                if c.kind == "measured" and c.n:
                    checked += 1
                    assert c.n == 4 and len(set(c.runs)) == 4
                    assert f"{c.value:.1f}" == f"{c.paper[0]:.1f}" and f"{c.std:.1f}" == f"{c.paper[1]:.1f}"
    # Table VI's main-teacher cell reuses Table I's runs; the other two teachers have none here
    vi = fill(TABLES["VI"], res, scores).cells[-1]
    assert [c.n for c in vi] == [4, 0, 0]
    assert checked == 5 + 5 + 3 + 1


def test_quoted_rows_match_the_paper_for_every_table():
    """Every quoted number and citation key of Tables I-VI, cell for cell, with no results at all."""
    from analysis.load import frames

    empty = frames([], [])
    tex = PAPER.read_text()
    for spec in TABLES.values():
        ours = tabular_rows(render.latex(fill(spec, empty)))
        paper = tabular_rows(tex, spec.label)
        assert len(ours) == len(paper), spec.id
        for row, mine, theirs in zip(spec.rows, ours, paper, strict=True):
            assert mine[0] == theirs[0], spec.id  # method name and citation key
            for cell, m, t in zip(row.cells, mine[1:], theirs[1:], strict=True):
                if cell.__class__.__name__ in ("Text", "Quoted"):
                    assert m == t, (spec.id, row.name)
                else:  # our cells are missing without results, and say so
                    assert m == "--", (spec.id, row.name)
