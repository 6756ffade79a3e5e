"""Where scenario files live and how a name becomes a file: the contract between runner and processes.

The scenarios are package data of ``vtav`` (``vtav/scenarios/*.toml``), found through the installed package
(:func:`importlib.resources.files`), so an installed copy finds its own. The package is named by its string
and resolved only when a scenario is looked up: ``protocols`` imports nothing of ours.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

SCENARIO_PACKAGE = "vtav"  # the package whose data holds the scenarios, under scenarios/


def scenario_dir() -> Path:
    """The folder of the scenario files, as installed (a folder on disk: the package is never zipped)."""
    return Path(os.fspath(resources.files(SCENARIO_PACKAGE) / "scenarios"))


def available() -> list[str]:
    return sorted(p.stem for p in scenario_dir().glob("*.toml"))


def resolve_scenario(name_or_path: str) -> Path:
    """A scenario name (``nominal``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise FileNotFoundError(f"scenario file {p} does not exist")
        return p
    cand = scenario_dir() / f"{name_or_path}.toml"
    if not cand.exists():
        raise FileNotFoundError(
            f"unknown scenario {name_or_path!r}; available: {', '.join(available()) or '(none)'}")
    return cand
