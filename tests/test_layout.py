"""The code's layout: one job per file (no Python file over 500 lines) and imports that run one way.

Every import statement counts, those inside functions too (a lazy import is still a dependency); only the
``if TYPE_CHECKING:`` blocks do not, since they never run.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "shared" / "langcost"
MAX_LINES = 500


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """The langcost modules a file imports, outside ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = {
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test)
        for stmt in block.body
        for n in ast.walk(stmt)
    }
    out: set[str] = set()
    for n in ast.walk(tree):
        if id(n) in skip:
            continue
        if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("langcost"):
            out.add(n.module)
            out.update(f"{n.module}.{a.name}" for a in n.names)
        elif isinstance(n, ast.Import):
            out.update(a.name for a in n.names if a.name.startswith("langcost"))
    return out


def graphs() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(module -> modules it imports, package -> packages it imports), langcost's own only."""
    files = {module_name(f): f for f in PACKAGE.rglob("*.py")}
    modules: dict[str, set[str]] = defaultdict(set)
    packages: dict[str, set[str]] = defaultdict(set)
    for name, path in files.items():
        for target in imports_of(path):
            if target in files and target != name:
                modules[name].add(target)
                a, b = package_of(name, files[name]), package_of(target, files[target])
                if a != b:
                    packages[a].add(b)
    return modules, packages


def package_of(name: str, path: Path) -> str:
    """``langcost.X`` for a module in package X; a module at the top is a package of its own."""
    parts = name.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 or path.name == "__init__.py" else name


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected parts of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_python_file_does_more_than_500_lines_of_work() -> None:
    files = [*PACKAGE.rglob("*.py"), *(ROOT / "services").glob("*.py")]
    sizes = {str(f.relative_to(ROOT)): len(f.read_text(encoding="utf-8").splitlines()) for f in files}
    assert len(sizes) > 100
    long = {name: n for name, n in sizes.items() if n > MAX_LINES}
    assert not long, f"split these by job: {long}"


def test_no_module_or_package_imports_one_that_imports_it_back() -> None:
    modules, packages = graphs()
    assert "langcost.world" in packages and "langcost.config" in packages["langcost.world"]  # the graph is read
    assert cycles(modules) == []
    assert cycles(packages) == []


def test_the_cycle_finder_finds_a_circle_through_three() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
