"""Rewrite the golden files from what the code does now, and print what changed:

    python -m tests.golden.regenerate            # both: tests/golden/runs.json and tests/golden/core.json
    python -m tests.golden.regenerate core       # one of them (runs: 40-80 s, core: about 15 s)
    python -m tests.golden.regenerate --check    # compare only, write nothing (exit 1 when something differs)

Only a change meant to alter behaviour regenerates them, and its commit says why (docs/testing.md, "Golden
tests").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from tests.golden import _core, _golden, _runs

TARGETS = {"runs": (_runs.FILE, _runs.ABOUT), "core": (_core.FILE, _core.ABOUT)}


def make(target: str) -> dict:
    if target == "runs":
        with tempfile.TemporaryDirectory(prefix="golden-runs-") as d:
            return _runs.fly_all(Path(d))
    return _core.fly_all()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.golden.regenerate", description=__doc__.splitlines()[0])
    ap.add_argument("targets", nargs="*", metavar="{runs,core}", help="which golden file (default: both)")
    ap.add_argument("--check", action="store_true", help="compare only; write nothing")
    args = ap.parse_args(argv)
    for t in args.targets:
        if t not in TARGETS:
            ap.error(f"unknown target {t!r}; accepted: {', '.join(TARGETS)}")
    changed = False
    for target in args.targets or list(TARGETS):
        path, about = TARGETS[target]
        t0 = time.monotonic()
        print(f"{target}: flying ...", flush=True)
        now = make(target)
        stored = _golden.load(path).get("entries", {})
        diff = _golden.report(stored, now)
        took = f"{time.monotonic() - t0:.0f} s"
        if not diff:
            print(f"{target}: unchanged, {len(now)} entries ({took})")
            continue
        changed = True
        print(f"{target}: {len(diff)} lines of differences ({took}):")
        print("\n".join(diff))
        if not args.check:
            _golden.save(path, {"about": about, "entries": now})
            print(f"{target}: wrote {path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path}")
    return 1 if changed and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
