"""``vtav test [PATH ...]``: the scenario files' expectations, run and judged (docs/testing.md).

Exit status: 0 every case met its expectations, 1 any did not, 2 a file or an argument was refused (nothing
ran), 3 a run could not run (it crashed, timed out, its worker died, the scheduler could not be reached)."""

from __future__ import annotations

import argparse
import sys

EXIT_MET, EXIT_NOT_MET, EXIT_REFUSED, EXIT_COULD_NOT_RUN = 0, 1, 2, 3


def parser() -> argparse.ArgumentParser:
    from plumbing import arguments as types
    from protocols.kinds import ControllerKind, EstimatorMode

    ap = types.ArgumentParser(
        prog="vtav test", description="Run the scenario files' [expect] in lockstep through the real processes and "
        "judge them: exit 0 all met, 1 any not met, 2 a file refused, 3 a run could not run.")
    ap.add_argument("paths", nargs="*", metavar="PATH",
                    help="scenario files, folders of them, or shipped scenario names (default: the shipped ones)")
    ap.add_argument("-k", dest="pattern", default=None, metavar="PATTERN",
                    help="only the runs whose name (scenario[controller-estimator-seed]) contains PATTERN, "
                         "or matches it as a glob (*, ?, [)")
    ap.add_argument("--controller", action="append", choices=ControllerKind.names(), default=None,
                    help="only this controller's cases (repeatable)")
    ap.add_argument("--estimator", action="append", choices=EstimatorMode.names(), default=None,
                    help="only this estimator's cases (repeatable)")
    ap.add_argument("--seeds", type=types.seeds, default=(1,), metavar="SPEC",
                    help="the seeds of each case: N, A-B or a comma list (default 1); a truth-estimator case "
                         "without link faults does not depend on the seed and runs once")
    ap.add_argument("--repeat", type=types.count, default=1, metavar="N", help="run each case N times")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=types.count, default=None, metavar="N",
                       help="workers of the local Dask cluster (default: one per two cores)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="a running Dask scheduler (tcp://HOST:8786) whose workers have the project installed")
    ap.add_argument("--junit", default=None, metavar="FILE", help="write a JUnit XML report")
    ap.add_argument("--artifacts", default=None, metavar="DIR",
                    help="keep each failing run's logs, metrics.json and figure in DIR/NAME/ (passing ones are not)")
    ap.add_argument("--fail-fast", action="store_true", help="stop at the first run that fails or cannot run")
    return ap


def main(argv: list[str]) -> int:
    from plumbing.arguments import PathRefused, output_dir, output_file
    from vtav.testing import cases, report

    a = parser().parse_args(argv)
    try:
        artifacts = output_dir(a.artifacts) if a.artifacts else None
        junit = output_file(a.junit) if a.junit else None
    except PathRefused as e:
        print(f"vtav test: {e}", file=sys.stderr)
        return EXIT_REFUSED
    found = cases.find(a.paths)
    for e in found.refused:
        print(f"vtav test: refused: {e}", file=sys.stderr)
    if found.refused:
        return EXIT_REFUSED
    todo = cases.runs(found, controllers=tuple(a.controller or ()), estimators=tuple(a.estimator or ()),
                      seeds=a.seeds, repeat=a.repeat, pattern=a.pattern)
    for p in found.skipped:
        print(f"vtav test: skipped {p} (no [expect])", file=sys.stderr)
    if not todo:
        print("vtav test: no case to run" + (f" matches -k {a.pattern!r}" if a.pattern else ""), file=sys.stderr)
        if junit:
            report.write_junit(junit, report.junit(found, [], settings(a)))
        return EXIT_MET if found.scenarios or found.skipped else EXIT_REFUSED
    print(f"vtav test: {len(todo)} runs of {len({(r.scenario.name, r.case) for r in todo})} cases", file=sys.stderr)

    def said(res: cases.Result) -> None:
        verdict = "ok" if res.passed else ("could not run" if res.error else "not met")
        print(f"  {res.run.name}: {verdict} ({res.wall_s:.0f} s)", file=sys.stderr, flush=True)

    try:
        results, cut = cases.execute(todo, workers=a.workers, scheduler=a.scheduler, artifacts=artifacts,
                                     fail_fast=a.fail_fast, on_result=said)
    except OSError as e:  # the scheduler cannot be reached (or the local cluster cannot start)
        print(f"vtav test: cannot run: {e}", file=sys.stderr)
        return EXIT_COULD_NOT_RUN
    print(report.table(found, results, cut))
    if junit:
        report.write_junit(junit, report.junit(found, results, settings(a)))
        print(f"junit: {junit}")
    code = report.exit_code(results)
    if cut and code == EXIT_MET:
        return 130
    return code


def settings(a: argparse.Namespace) -> dict:
    """The run's settings, as the JUnit report's properties."""
    from vtav.sweep.points import project_version

    return {"version": project_version(), "mode": "lockstep", "seeds": ",".join(map(str, a.seeds)),
            "repeat": a.repeat, "controllers": ",".join(a.controller or ()) or "the scenarios'",
            "estimators": ",".join(a.estimator or ()) or "the scenarios'", "pattern": a.pattern or "",
            "engine": a.scheduler or f"local Dask cluster ({a.workers or 'default'} workers)"}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
