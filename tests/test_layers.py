"""Imports flow one way: every import of every project module (lazy ones inside functions and
TYPE_CHECKING blocks included) goes down the floors that docs/architecture.md declares, never up,
never sideways to a sibling on the same floor, and never across a pair its "never imports" table
names. The tables are read from the document itself, so the map on the wall and the code cannot
disagree without this test failing."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("harness", "sweeps", "analysis", "paper_tables", "reproduce")
DOC = ROOT / "docs" / "architecture.md"


def _table(section: str) -> list[list[str]]:
    """The rows (cells as text) of the first Markdown table under the heading `section`."""
    text = DOC.read_text()
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    lines = body.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2:]:  # past the header and its rule
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _names(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def floors() -> dict[str, int]:
    """unit (a harness sub-package or module, or a top-level package) -> its floor."""
    out = {}
    for row in _table("The floors"):
        for unit in _names(row[1]):
            assert unit not in out, f"{unit} stands on two floors of {DOC.name}"
            out[unit] = int(row[0])
    return out


def nevers() -> list[tuple[str, set[str], set[str]]]:
    """(unit, units it never imports, files excepted) from the "never imports" table."""
    text = DOC.read_text().split("## The floors\n", 1)[1].split("\n## ", 1)[0]
    body = text.split("| never imports |", 1)[1]
    out = []
    for line in body.splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        out.append((_names(cells[0])[0], set(_names(cells[1])), set(_names(cells[2]))))
    return out


def unit_of(module: str) -> str:
    """The unit a dotted module belongs to: `harness.eval.runner` -> `harness.eval`,
    `harness.config` -> `harness.config`, `sweeps.search.cli` -> `sweeps`."""
    parts = module.split(".")
    return parts[0] if parts[0] != "harness" or len(parts) == 1 else ".".join(parts[:2])


def _is_module(dotted: str) -> bool:
    path = ROOT.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imports_of(source: str, module: str, is_package: bool = False) -> list[tuple[str, int]]:
    """(imported project module, line) of every import statement in `source`, wherever it stands;
    `from pkg import name` counts as an import of `pkg.name` when that is a module."""
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.append((sub if _is_module(sub) else target, node.lineno))
    return [(m, line) for m, line in out if m.split(".")[0] in PACKAGES]


def project_modules() -> list[tuple[Path, str]]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            out.append((path, ".".join(rel.parts).removesuffix(".__init__")))
    return out


def violations(module: str, source: str, where: str, floor: dict[str, int],
               never: list[tuple[str, set[str], set[str]]], is_package: bool = False) -> list[str]:
    src_unit = unit_of(module)
    out = []
    for target, line in imports_of(source, module, is_package):
        dst_unit = unit_of(target)
        if dst_unit == src_unit:
            continue
        for unit in (src_unit, dst_unit):
            if unit not in floor:
                out.append(f"{where}:{line}: {unit} stands on no floor of docs/architecture.md: add it to the table")
        if src_unit not in floor or dst_unit not in floor:
            continue
        if floor[dst_unit] >= floor[src_unit]:
            how = "a sibling on the same floor" if floor[dst_unit] == floor[src_unit] else "a higher floor"
            out.append(f"{where}:{line}: {src_unit} (floor {floor[src_unit]}) imports {target}, {how} "
                       f"(floor {floor[dst_unit]}): move the helper down, or register it from the package that owns it")
        for unit, forbidden, excepted in never:
            if src_unit == unit and dst_unit in forbidden and where not in excepted:
                out.append(f"{where}:{line}: {src_unit} imports {target}, which docs/architecture.md says it never does")
    return out


def test_every_import_goes_down_the_documented_floors():
    floor, never = floors(), nevers()
    problems = []
    for path, module in project_modules():
        where = str(path.relative_to(ROOT))
        problems += violations(module, path.read_text(), where, floor, never, path.name == "__init__.py")
    assert not problems, "imports that break the floors:\n" + "\n".join(problems)


def test_every_floor_entry_is_a_real_package_or_module():
    missing = [unit for unit in floors() if not _is_module(unit)]
    assert not missing, f"docs/architecture.md names floors for modules that do not exist: {missing}"


@pytest.mark.parametrize(("module", "source", "expect"), [
    # a lazy import inside a function, one floor up: the kind that hides best
    ("harness.config", "def f():\n    from harness.benchmarks.records import get\n    from harness.eval import runner\n",
     "imports harness.eval.runner, a higher floor"),
    # a sibling on the same floor
    ("harness.models.policy", "from harness.cache import FeatureCache\n", "a sibling on the same floor"),
    # `from package import module` is the module, not the package face
    ("harness.data.dataset", "from harness import results\nfrom harness.train import loop\n", "imports harness.train.loop"),
    # the harness never reaches the layers above it
    ("harness.eval.runner", "import sweeps.cells\n", "imports sweeps.cells, a higher floor"),
    # floors allow it, the never table does not
    ("harness.train.loop", "from harness.teachers import registry\n", "which docs/architecture.md says it never does"),
    ("harness.newpkg.x", "from harness import errors\n", "harness.newpkg stands on no floor"),
])
def test_the_checker_catches_what_it_should(module, source, expect):
    found = violations(module, source, "x.py", floors(), nevers())
    assert any(expect in v for v in found), found


def test_the_checker_passes_what_flows_down():
    ok = "from harness.errors import ThawError\n\ndef f():\n    from harness.models.policy import QwenGR00T\n"
    assert violations("harness.eval.server", ok, "x.py", floors(), nevers()) == []
