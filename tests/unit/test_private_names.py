"""No module reads another package's private names: a ``_name`` (a module's function, class or constant, or a
private module itself) is used only inside the package that declares it. A name one package needs of another
is part of that package's surface and is named so. Checked on the project's modules (tests may look inside:
that is what a unit test of one layer does): ``from M import _x``, ``import M._x``, and ``alias._x`` where
``alias`` is a module of the project bound by an import. Dunder names (``__version__``) are not private."""

import ast
from pathlib import Path

import pytest

from tests.unit.test_import_circles import PACKAGES, ROOT, module_name, project_modules

pytestmark = pytest.mark.unit


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _package_of(module: str, known: dict[str, Path]) -> str:
    """The package a module belongs to (a package's ``__init__`` is its own package)."""
    path = known[module]
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _resolve(target: str, known: dict[str, Path]) -> str | None:
    while target and target not in known:
        target = target.rpartition(".")[0]
    return target or None


def reads_of_private_names(name: str, path: Path, known: dict[str, Path]):
    """``(line, what)`` of each private name of another package that module ``name`` reads."""
    tree = ast.parse(path.read_text())
    here = _package_of(name, known)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    modules: dict[str, str] = {}  # local name -> project module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                m = _resolve(a.name, known)
                if m is None:
                    continue
                parts = a.name.split(".")
                if any(_private(p) for p in parts) and _package_of(m, known) != here:
                    yield node.lineno, a.name
                if a.asname:
                    modules[a.asname] = m
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if _resolve(source, known) is None:
                continue
            for a in node.names:
                sub = f"{source}.{a.name}"
                if sub in known:  # a module: its package is its own
                    if _private(a.name) and _package_of(sub, known) != here:
                        yield node.lineno, sub
                    modules[a.asname or a.name] = sub
                elif _private(a.name) and _package_of(_resolve(source, known), known) != here:
                    yield node.lineno, f"{source}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules:
            m = modules[node.value.id]
            if _private(node.attr) and _package_of(m, known) != here:
                yield node.lineno, f"{m}.{node.attr}"


KNOWN = project_modules()


@pytest.mark.parametrize("name", sorted(KNOWN), ids=str)
def test_no_module_reads_another_packages_private_names(name):
    found = sorted(set(reads_of_private_names(name, KNOWN[name], KNOWN)))
    assert not found, (f"{KNOWN[name].relative_to(ROOT)} reads private names of another package: "
                       + ", ".join(f"line {line}: {what}" for line, what in found))


def test_the_check_finds_a_private_read_across_packages_and_leaves_one_inside_alone(tmp_path):
    known = dict(KNOWN)
    a = tmp_path / "a.py"
    a.write_text("from protocols.columnlog import _read_raw\nfrom protocols import hil\nhil._x\n"
                 "import protocols.columnlog as cl\ncl._y\ncl.__doc__\n")
    known["gcs.fake"] = a
    found = {what for _, what in reads_of_private_names("gcs.fake", a, known)}
    assert found == {"protocols.columnlog._read_raw", "protocols.hil._x", "protocols.columnlog._y"}
    b = tmp_path / "b.py"
    b.write_text("from protocols.columnlog import _read_raw\n")
    known["protocols.fake"] = b
    assert not list(reads_of_private_names("protocols.fake", b, known))
    assert module_name(ROOT / "gcs" / "cli.py") == "gcs.cli" and "gcs" in PACKAGES
