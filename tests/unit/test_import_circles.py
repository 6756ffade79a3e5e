"""No import circle among the project's modules: every import counts, at module level, inside a function and
under ``if TYPE_CHECKING:`` (a circle of design is a circle), relative ones resolved, and an import of
``pkg.sub.mod`` is one of ``pkg`` and ``pkg.sub`` too (their ``__init__`` runs first). Beside the floors of
test_codebase.py (which package may import which), this is the rule inside a package."""

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocols", "plumbing", "simulator", "autopilot", "gcs", "vtav")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def imported(name: str, path: Path, tree: ast.AST, known: set[str]) -> set[str]:
    """The project modules that module ``name`` (at ``path``) imports anywhere in its text."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 2)}  # itself and its packages

    def resolve(target: str) -> str | None:
        """``target`` or the nearest enclosing module of it that is ours (``pkg.mod.Class`` is ``pkg.mod``)."""
        while target and target not in known:
            target = target.rpartition(".")[0]
        return target or None

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                assert base, f"{name}: relative import beyond the top package"
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # from M import x: the module M.x when there is one, else M itself
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in known else module for a in node.names]
        else:
            continue
        for t in targets:
            m = resolve(t)
            if m is None or m == name:
                continue
            out.add(m)
            # importing pkg.sub.mod runs pkg and pkg.sub first: those count too, but for the importer's own
            # packages (running already when it runs)
            m = m.rpartition(".")[0]
            while m and m not in own:
                if m in known:  # not a folder without an __init__.py
                    out.add(m)
                m = m.rpartition(".")[0]
    return out


def import_graph() -> dict[str, set[str]]:
    mods = project_modules()
    known = set(mods)
    return {name: imported(name, path, ast.parse(path.read_text()), known) for name, path in mods.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle through each strongly connected group of modules (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    groups: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                group = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    group.append(w)
                    if w == v:
                        break
                if len(group) > 1:
                    groups.append(sorted(group))
    return [_circle_in(graph, set(g)) for g in groups]


def _circle_in(graph: dict[str, set[str]], group: set[str]) -> list[str]:
    """A shortest circle from the first module of ``group`` back to itself, inside the group."""
    start = min(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & group):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no circle in {sorted(group)}")  # pragma: no cover


def test_the_graph_finds_what_a_module_imports():
    known = {"pkg", "pkg.a", "pkg.b", "pkg.sub", "pkg.sub.c", "other"}
    src = ("from __future__ import annotations\nfrom typing import TYPE_CHECKING\nimport pkg.a\n"
           "from pkg.sub.c import Thing\nif TYPE_CHECKING:\n    from .. import b\n"
           "def f():\n    import other\n")
    # module, TYPE_CHECKING and function levels; not its own packages (pkg, pkg.sub)
    assert imported("pkg.sub.d", Path("pkg/sub/d.py"), ast.parse(src), known) == {
        "pkg.a", "pkg.sub.c", "pkg.b", "other"}
    # relative imports resolved from a module and from a package's __init__
    assert imported("pkg.sub.d", Path("pkg/sub/d.py"), ast.parse("from . import c\nfrom ..a import x\n"),
                    known) == {"pkg.sub.c", "pkg.a"}
    assert imported("pkg.sub", Path("pkg/sub/__init__.py"), ast.parse("from .c import y\nfrom .. import b\n"),
                    known) == {"pkg.sub.c", "pkg.b"}
    # a name taken from its own package is an import of that package's __init__
    assert imported("pkg.sub.d", Path("pkg/sub/d.py"), ast.parse("from pkg.sub import helper\n"), known) == {
        "pkg.sub"}
    # a module of another package: that package too (its __init__ runs first)
    assert imported("other", Path("other.py"), ast.parse("from pkg.sub.c import x\n"), known) == {
        "pkg", "pkg.sub", "pkg.sub.c"}


def test_a_circle_is_named():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    assert circles(graph) == [["a", "b", "c", "a"]]


def test_no_import_circle_anywhere():
    graph = import_graph()
    found = circles(graph)
    assert not found, "import circles: " + "; ".join(
        " -> ".join(c) + f" (of the knot {', '.join(sorted(_knot(graph, c[0])))})" for c in found)


def _knot(graph: dict[str, set[str]], start: str) -> set[str]:
    """The modules on some circle through ``start``: those it reaches that reach it back."""
    def reach(v: str, edges) -> set[str]:
        seen, todo = {v}, [v]
        while todo:
            for w in edges(todo.pop()):
                if w not in seen:
                    seen.add(w)
                    todo.append(w)
        return seen

    back = {v: {u for u in graph if v in graph[u]} for v in graph}
    return reach(start, graph.__getitem__) & reach(start, back.__getitem__)
