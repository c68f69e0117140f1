"""Docs that cannot go stale: every project dotted name (`harness.eval.server.OPENPI_KEYS`) and
every project path (`harness/config.py`, `docs/miniature.md`) that README.md, docs/*.md or a
docstring or comment of the code cites exists; every `path:LINE` citation lands on the line that
defines the name cited beside it; and every README/docs code block marked runnable runs.

A fenced block is runnable when its info string carries the word `runnable` (```` ```bash runnable ````):
it runs with `bash -euo pipefail` in a fresh temporary folder, the project's `thaw` first on PATH.
Mark only blocks that take seconds and need nothing but the installed project.
Names are resolved statically (the module file, then a top-level or class-level definition in it),
so nothing is imported and the whole check takes well under a second."""

from __future__ import annotations

import ast
import io
import os
import re
import subprocess
import sys
import tokenize
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("harness", "sweeps", "analysis", "paper_tables", "reproduce")
TOP = (*PACKAGES, "docs", "tests", ".ci")
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_ROOTS = "|".join(PACKAGES)
_TOPS = "|".join(re.escape(t) for t in TOP)
DOTTED = re.compile(rf"(?<![\w./-])((?:{_ROOTS})(?:\.[A-Za-z_]\w*)+)(?::([A-Za-z_]\w*))?")
PATH = re.compile(rf"(?<![\w./-])((?:{_TOPS})/[\w./*-]*[\w*/])(?::(\d+))?")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```", re.M | re.S)


@cache
def _definitions(path: Path) -> dict[str, set[str]]:
    """Top-level names of a module (defs, classes, assignments, imports) -> their members."""
    tree = ast.parse(path.read_text())
    out: dict[str, set[str]] = {}

    def targets(node) -> list[str]:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            return [node.name]
        if isinstance(node, ast.Assign):
            return [t.id for t in node.targets if isinstance(t, ast.Name)]
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            return [node.target.id]
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            return [(a.asname or a.name).split(".")[0] for a in node.names]
        return []

    for node in tree.body:
        for name in targets(node):
            members = out.setdefault(name, set())
            if isinstance(node, ast.ClassDef):
                for sub in node.body:
                    members.update(targets(sub))
    return out


def _module_file(parts: list[str]) -> Path | None:
    path = ROOT.joinpath(*parts)
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    return None


def dotted_problem(name: str) -> str | None:
    """None when `name` (a module, a module's definition, or a class member) exists, else why not."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        module = _module_file(parts[:cut])
        if module is None:
            if ROOT.joinpath(*parts[:cut]).is_dir() and cut == len(parts):
                return None  # a data folder named like a package (harness.presets)
            continue
        rest = parts[cut:]
        if not rest:
            return None
        defs = _definitions(module)
        if rest[0] not in defs:
            if module.name == "__init__.py" and "__getattr__" in defs:
                return None  # lazy exports: the name is handed on at first use
            return f"{'.'.join(parts[:cut])} defines no '{rest[0]}'"
        if len(rest) > 1 and defs[rest[0]] and rest[1] not in defs[rest[0]]:
            return f"{'.'.join(parts[:cut + 1])} has no member '{rest[1]}'"
        return None
    return f"no module {parts[0]}.{parts[1]}" if len(parts) > 1 else f"no module {name}"


def path_problem(path: str, line: str | None, context: str) -> str | None:
    if "*" in path:
        return None if list(ROOT.glob(path.rstrip("/"))) else f"'{path}' matches no file"
    target = ROOT / path.rstrip("/")
    if not target.exists():
        return f"'{path}' does not exist"
    if line is None:
        return None
    lines = target.read_text().splitlines()
    n = int(line)
    if not 1 <= n <= len(lines):
        return f"'{path}:{line}' is past the end of the file ({len(lines)} lines)"
    m = re.match(r"\s*(?:async\s+)?(?:def|class)\s+(\w+)", lines[n - 1])
    if m is None:
        return f"'{path}:{line}' is not a def or class line: {lines[n - 1].strip()[:60]!r}"
    if not re.search(rf"`(?:\w+\.)*{m.group(1)}`", context):
        where = [i + 1 for i, text in enumerate(lines) if re.match(rf"\s*(?:async\s+)?(?:def|class)\s+{m.group(1)}\b", text)]
        return f"'{path}:{line}' defines {m.group(1)}, which the text beside it does not name (lines defining it: {where})"
    return None


def references(text: str) -> list[tuple[str, str | None, str]]:
    """("dotted" | "path", the reference, its line number or None) in `text`."""
    out = []
    for m in DOTTED.finditer(text):
        name = m.group(1).rstrip(".")
        if name.endswith((".py", ".md", ".yaml", ".json", ".sh", ".png", ".tex")):
            continue  # a file name with dots (harness.py files are paths, found below)
        out.append(("dotted", name + (f".{m.group(2)}" if m.group(2) else ""), None))
    for m in PATH.finditer(text):
        out.append(("path", m.group(1), m.group(2)))
    return out


def _doc_spans(text: str) -> list[tuple[int, str, str]]:
    """(line number, code text, the text around it) of every inline code span and fenced block."""
    out = []
    for m in FENCE.finditer(text):
        out.append((text.count("\n", 0, m.start()) + 1, m.group(2), m.group(2)))
    prose = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    for n, line in enumerate(prose.splitlines(), 1):
        for m in CODE_SPAN.finditer(line):
            out.append((n, m.group(1), line))
    return out


def _code_texts(path: Path) -> list[tuple[int, str]]:
    """(line, text) of every docstring and comment of a module."""
    source = path.read_text()
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string))
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                out.append((node.body[0].lineno, doc))
    return out


def _problems(where: str, kind: str, ref: str, line: str | None, context: str) -> str | None:
    why = dotted_problem(ref) if kind == "dotted" else path_problem(ref, line, context)
    return f"{where}: {why}" if why else None


def test_docs_cite_only_what_exists():
    problems = []
    for doc in DOCS:
        for n, code, context in _doc_spans(doc.read_text()):
            for kind, ref, line in references(code):
                problems.append(_problems(f"{doc.relative_to(ROOT)}:{n}", kind, ref, line, context))
    problems = sorted({p for p in problems if p})
    assert not problems, "stale references in the docs:\n" + "\n".join(problems)


def test_docstrings_and_comments_cite_only_what_exists():
    problems = []
    for pkg in (*PACKAGES, "tests"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if ".compat-envs" in path.parts:
                continue
            for n, text in _code_texts(path):
                for kind, ref, line in references(text):
                    problems.append(_problems(f"{path.relative_to(ROOT)}:{n}", kind, ref, line, text))
    problems = sorted({p for p in problems if p})
    assert not problems, "stale references in docstrings and comments:\n" + "\n".join(problems)


@pytest.mark.parametrize(("text", "stale"), [
    ("see `harness.config.layer`", True),  # a function that is not there
    ("see `harness.config.with_benchmark`", False),
    ("see `harness.nowhere.thing`", True),  # a module that is not there
    ("`harness.eval.server.OPENPI_KEYS`", False),
    ("`harness.models.policy.QwenGR00T.predict_action`", False),  # a class member
    ("`harness.models.policy.QwenGR00T.no_such_method`", True),
    ("`docs/no-such-page.md`", True),
    ("`harness/presets/*.yaml`", False),
    ("`harness/config.py:1`", True),  # line 1 defines nothing
])
def test_the_reference_check_catches_what_it_should(text, stale):
    found = [p for kind, ref, line in references(text) if (p := _problems("x", kind, ref, line, text))]
    assert bool(found) == stale, found


def runnable_blocks() -> list[tuple[str, str]]:
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for m in FENCE.finditer(text):
            words = m.group(1).split()
            if "runnable" in words:
                out.append((f"{doc.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}", m.group(2)))
    return out


def test_some_blocks_are_marked_runnable():
    assert runnable_blocks(), "no README or docs code block is marked runnable (```bash runnable)"


@pytest.mark.parametrize(("where", "code"), runnable_blocks(), ids=[w for w, _ in runnable_blocks()])
def test_runnable_blocks_run(where, code, tmp_path):
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{where} failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
