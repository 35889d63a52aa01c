"""The project's shape, as rules a change cannot quietly break: nothing below ``torchsil/cli`` imports the CLI, no
import cycle among torchsil's modules (lazy imports inside functions included), the tests import neither the
benchmarks nor the studies, and no script edits ``sys.path``."""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "torchsil"


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def imported(path: Path, known: set[str]) -> set[str]:
    """Every module of ``known`` that ``path`` imports, at module level or inside functions (relative imports
    resolved; ``from a import b`` counts as ``a.b`` when that is a module, else as ``a``; imports under
    ``if TYPE_CHECKING:`` are not run and do not count)."""
    name = _module_name(path) if path.is_relative_to(PACKAGE) else ""
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    tree = ast.parse(path.read_text(), str(path))
    for block in ast.walk(tree):  # `if TYPE_CHECKING:` imports never run: annotations only
        if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test):
            block.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = name.split(".") if is_package else name.split(".")[:-1]
                parts = parts[:len(parts) - (node.level - 1)]
                base = ".".join(parts + ([base] if base else []))
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in known else base)
    return {m for m in out if m in known}


def graph() -> dict[str, set[str]]:
    """Module → the torchsil modules it imports, less its own parent packages (importing a submodule runs them)."""
    known = set(MODULES)
    return {m: {t for t in imported(p, known) if t != m and not m.startswith(t + ".")} for m, p in MODULES.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(g)))
    try:
        for v in sorted(g):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return found


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_nothing_below_the_cli_imports_it():
    upward = sorted((m, t) for m, targets in graph().items() for t in targets
                    if t.startswith("torchsil.cli") and not (m.startswith("torchsil.cli") or m == "torchsil.__main__"))
    assert upward == [], upward


def test_no_import_cycle():
    assert cycles(graph()) == []


def _scripts(folder: str) -> list[Path]:
    return sorted((REPO / folder).rglob("*.py")) if (REPO / folder).is_dir() else []


@pytest.mark.parametrize("folder", ["benchmarks", "studies"])
def test_scripts_do_not_edit_sys_path(folder):
    edits = []
    for p in _scripts(folder):
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name) \
                    and node.value.id == "sys":
                edits.append(str(p.relative_to(REPO)))
                break
    assert edits == [], edits


def test_tests_import_neither_benchmarks_nor_studies():
    script_modules = {p.stem for f in ("benchmarks", "studies") for p in _scripts(f)} | {"benchmarks", "studies"}
    own = {p.stem for p in (REPO / "tests").rglob("*.py")}  # a test helper may share a name with a script
    offenders = []
    for p in sorted((REPO / "tests").rglob("*.py")):
        if p == Path(__file__).resolve():
            continue
        text = p.read_text()
        if "spec_from_file_location" in text and ("benchmarks" in text or "studies" in text):
            offenders.append(f"{p.relative_to(REPO)}: loads a script by path")  # the old benchmark loader's way
        for node in ast.walk(ast.parse(text, str(p))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            for n in names:
                top = n.split(".")[0]
                if top in script_modules and top not in own:
                    offenders.append(f"{p.relative_to(REPO)}: {n}")
    assert offenders == [], offenders
