"""House rules that a test can check: lint clean, a docstring at the top of every module, and the direction
of dependencies between the top-level packages. A file is as long as its one job needs: no line cap."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocols", "plumbing", "simulator", "autopilot", "gcs", "vtav")
# who may import whom (protocols, the wire and file formats, depends on nothing of ours; the plumbing beside it
# only on protocols; the three processes never on each other)
ALLOWED = {
    "protocols": {"protocols"},
    "plumbing": {"plumbing", "protocols"},
    "simulator": {"simulator", "plumbing", "protocols"},
    "autopilot": {"autopilot", "plumbing", "protocols"},
    "gcs": {"gcs", "plumbing", "protocols"},
    "vtav": set(PACKAGES),
}


def modules():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def test_ruff_is_clean():
    p = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.parametrize("path", list(modules()), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_module_says_what_it_is_for(path):
    tree = ast.parse(path.read_text())
    doc = ast.get_docstring(tree)
    if path.name == "__init__.py" and not tree.body:
        return
    assert doc, f"{path.relative_to(ROOT)} has no module docstring"


@pytest.mark.parametrize("path", list(modules()), ids=lambda p: str(p.relative_to(ROOT)))
def test_dependencies_point_the_right_way(path):
    pkg = path.relative_to(ROOT).parts[0]
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        for n in names:
            top = n.split(".")[0]
            if top in PACKAGES:
                assert top in ALLOWED[pkg], f"{path.relative_to(ROOT)} imports {n}: {pkg} must not depend on {top}"


# the core's surface: its public methods (read-only properties included), its latest record, and the
# parameter store it was given
def _core_surface() -> set[str]:
    tree = ast.parse((ROOT / "autopilot" / "core.py").read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Autopilot")
    methods = {f.name for f in cls.body if isinstance(f, ast.FunctionDef) and not f.name.startswith("_")}
    return methods | {"latest", "params"}


def _reads_of_the_core(tree: ast.AST):
    """(line, attribute) of every ``core.X`` and ``self.core.X``."""
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute):
            continue
        v = node.value
        if (isinstance(v, ast.Name) and v.id == "core") or (
                isinstance(v, ast.Attribute) and v.attr == "core" and isinstance(v.value, ast.Name)
                and v.value.id == "self"):
            yield node.lineno, node.attr


OUTSIDE_THE_CORE = [p for pkg in ("autopilot", "gcs", "vtav") for p in sorted((ROOT / pkg).rglob("*.py"))
                    if p != ROOT / "autopilot" / "core.py"]


@pytest.mark.parametrize("path", OUTSIDE_THE_CORE, ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_outside_the_core_reads_its_attributes(path):
    surface = _core_surface()
    bad = [f"line {n}: core.{a}" for n, a in _reads_of_the_core(ast.parse(path.read_text())) if a not in surface]
    assert not bad, (f"{path.relative_to(ROOT)} reads the core's attributes ({', '.join(bad)}); use its public "
                     f"methods or its latest record: {', '.join(sorted(surface))}")


def test_the_core_surface_rule_can_fail():
    tree = ast.parse("def f(core, self):\n    core.armed\n    self.core._ctx\n    core.status()\n")
    assert [a for _, a in _reads_of_the_core(tree) if a not in _core_surface()] == ["armed", "_ctx"]
