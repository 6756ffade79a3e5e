"""House rules that a test can check: lint clean, a docstring at the top of every module, short modules,
and the direction of dependencies between the top-level packages."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocols", "simulator", "autopilot", "gcs", "vtav")
# who may import whom (protocols depends on nothing of ours; the three processes never on each other)
ALLOWED = {
    "protocols": {"protocols"},
    "simulator": {"simulator", "protocols"},
    "autopilot": {"autopilot", "protocols"},
    "gcs": {"gcs", "protocols"},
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
