"""Where scenario files live and how a name becomes a file: the contract between runner and processes."""

from __future__ import annotations

from pathlib import Path

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "vtav" / "scenarios"


def available() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario(name_or_path: str) -> Path:
    """A scenario name (``nominal``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise FileNotFoundError(f"scenario file {p} does not exist")
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.toml"
    if not cand.exists():
        raise FileNotFoundError(
            f"unknown scenario {name_or_path!r}; available: {', '.join(available()) or '(none)'}")
    return cand
