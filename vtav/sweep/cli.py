"""``vtav sweep run | plot | table``: the command line of campaigns (``docs/sweeps.md``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plumbing import arguments as types


def build_parser() -> argparse.ArgumentParser:
    ap = types.ArgumentParser(prog="vtav sweep", description="Campaigns of scenario runs over axes, on Dask.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run every point of a sweep file not yet in DIR/results")
    r.add_argument("file", help="the sweep file (TOML), or the name of a shipped one (robustness)")
    r.add_argument("--out", required=True, help="the campaign's folder (results in DIR/results/)")
    r.add_argument("--workers", type=types.count, default=None,
                   help="workers of the local cluster, 1 or more (default: one per two cores)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://HOST:8786) instead of a local cluster")
    r.add_argument("--keep-logs", action="store_true", help="keep each run's logs in DIR/logs/KEY/")
    r.add_argument("--dry-run", action="store_true", help="resolve and check every point, run nothing")
    r.add_argument("--retry-errors", action="store_true",
                   help="run again the points whose row is an error (the new row replaces it in plot and table)")
    p = sub.add_parser("plot", help="heat maps over two axes (line plots over one), a panel per controller")
    p.add_argument("dir", help="the campaign's folder")
    p.add_argument("--x", required=True, help="the axis across (a dotted key of the sweep file)")
    p.add_argument("--y", default=None, help="the axis up (none: line plots over --x)")
    p.add_argument("--metric", default="settling_time_s", help="the column shown as colour (settling_time_s)")
    p.add_argument("--map", default=None, help="only the rows of this map of the sweep file")
    p.add_argument("-o", "--output", required=True, help="the PNG to write")
    t = sub.add_parser("table", help="a summary: outcomes and medians per map and controller")
    t.add_argument("dir", help="the campaign's folder")
    return ap


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    if a.cmd == "run":
        return _run(a)
    from vtav.sweep import results

    if not results.results_dir(Path(a.dir)).is_dir():
        print(f"vtav sweep: no results in {a.dir} (expected {results.results_dir(Path(a.dir))}/)", file=sys.stderr)
        return 2
    df = results.read(Path(a.dir))
    campaign = Path(a.dir) / "sweep.toml"  # what the results were made from: the maps that share a run
    if campaign.exists():
        from plumbing.schema import ConfigError
        from vtav.sweep import points, spec

        try:
            df = results.with_shared_runs(df, points.resolve(spec.load(campaign)))
        except (ConfigError, OSError) as e:
            print(f"vtav sweep: {campaign} no longer resolves ({e}); runs two maps share show in one only",
                  file=sys.stderr)
    if a.cmd == "table":
        from vtav.sweep.table import table

        print(table(df))
        return 0
    from vtav.sweep.plot import PlotError, plot

    try:
        png = plot(df, a.x, a.y, a.metric, types.output_file(a.output), a.map)
    except (PlotError, types.PathRefused) as e:
        print(f"vtav sweep: {e}", file=sys.stderr)
        return 2
    print(f"figure: {png}")
    return 0


def _run(a) -> int:
    from plumbing.schema import ConfigError
    from vtav.sweep import points, spec

    if a.workers is not None and a.scheduler:
        print("vtav sweep: --workers sizes the local cluster; with --scheduler the cluster has its own workers",
              file=sys.stderr)
        return 2
    try:
        sweep = spec.load(a.file)
        runs = points.resolve(sweep)
    except ConfigError as e:
        print(f"vtav sweep: {e}", file=sys.stderr)
        return 2
    from vtav.sweep import results
    from vtav.sweep.engine import local_workers, run_campaign

    out = Path(a.out)
    done = results.done_keys(out, errors=not a.retry_errors)
    distinct = {p.key for p in runs}
    n_todo = len(distinct - done)
    where = a.scheduler or f"a local cluster of {a.workers or local_workers()} workers"
    shared = f" ({len(runs) - len(distinct)} shared by two maps, run once)" if len(distinct) < len(runs) else ""
    print(f"{a.file}: {len(runs)} runs ({len(sweep.points())} points x {len(sweep.controllers)} controllers x "
          f"{len(sweep.seeds)} seeds), {len(distinct)} distinct{shared}; {len(distinct) - n_todo} already in "
          f"{out}; {n_todo} to run on {where}")
    if a.dry_run or n_todo == 0:
        return 0
    try:
        types.output_dir(out)
    except types.PathRefused as e:
        print(f"vtav sweep: {e}", file=sys.stderr)
        return 2
    (out / "sweep.toml").write_text(spec.find(a.file).read_text())  # what the results were made from
    try:
        s = run_campaign(runs, out, workers=a.workers, scheduler=a.scheduler, keep_logs=a.keep_logs,
                         retry_errors=a.retry_errors)
    except OSError as e:  # a scheduler that cannot be reached
        print(f"vtav sweep: cannot reach the scheduler {a.scheduler}: {e}", file=sys.stderr)
        return 2
    print(f"ran {s.ran} runs in {s.wall_s:.1f} s ({s.errors} errors); results in {results.results_dir(out)}")
    if s.interrupted:
        print("vtav sweep: interrupted; the finished runs are saved, run again to resume", file=sys.stderr)
        return 130
    return 0
