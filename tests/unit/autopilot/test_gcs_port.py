"""The rooms of the MAVLink ground-station link use of the link only what their port declares
(autopilot/links/mavlink_gcs/port.py), and the link fills the whole port."""

import ast
from pathlib import Path

import pytest

from autopilot.links.mavlink_gcs import port as gcs_port
from autopilot.links.mavlink_gcs.link import GcsLink

pytestmark = pytest.mark.unit
LINKS = Path(__file__).resolve().parents[3] / "autopilot" / "links" / "mavlink_gcs"
ROOMS = ("commands", "modes", "params", "rates", "setpoints")


def members(proto) -> set[str]:
    return set(proto.__annotations__) | {n for n, v in vars(proto).items()
                                         if not n.startswith("_") and (callable(v) or isinstance(v, property))}


def _is_link(node: ast.AST) -> bool:
    """``link`` or ``self.link``."""
    return (isinstance(node, ast.Name) and node.id == "link") or (
        isinstance(node, ast.Attribute) and node.attr == "link" and isinstance(node.value, ast.Name)
        and node.value.id == "self")


def uses(tree: ast.AST) -> set[str]:
    """``X`` of every ``link.X`` and ``X.Y`` of every ``link.X.Y`` (``link`` or ``self.link``)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_link(node.value):
            out.add(node.attr)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute) and _is_link(node.value.value):
            out.add(f"{node.value.attr}.{node.attr}")
    return out


@pytest.mark.parametrize("room", ROOMS)
def test_a_room_uses_only_its_port(room):
    port = members(gcs_port.GcsPort)
    siblings = {"modes": members(gcs_port.ModesPort), "setpoints": members(gcs_port.SetpointsPort)}
    for use in sorted(uses(ast.parse((LINKS / f"{room}.py").read_text()))):
        first, _, then = use.partition(".")
        assert first in port, f"{room} uses link.{first}, which autopilot/links/mavlink_gcs/port.py does not declare"
        if then and first in siblings:
            assert then in siblings[first], f"{room} uses link.{use}, not in the port of that room"


def test_the_link_fills_the_port():
    tree = ast.parse((LINKS / "link.py").read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "GcsLink")
    init = next(f for f in cls.body if isinstance(f, ast.FunctionDef) and f.name == "__init__")
    assigned = {t.attr for node in ast.walk(init) if isinstance(node, ast.Assign) for t in node.targets
                if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self"}
    missing = members(gcs_port.GcsPort) - assigned - set(dir(GcsLink))
    assert not missing, f"GcsLink lacks {sorted(missing)} of its rooms' port"
