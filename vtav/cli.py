"""``vtav``: the one entry point (sim, autopilot, scenario, test, sweep, sitl, gcs, log, router)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def scenario_parser() -> argparse.ArgumentParser:
    """``vtav scenario list | run | compare``."""
    from plumbing import arguments as types
    from protocols.kinds import ControllerKind, EstimatorMode, Kinematics

    ap = types.ArgumentParser(prog="vtav scenario", description="Run the paper's scenarios in lockstep.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="the scenarios, one line each")
    for name in ("run", "compare"):
        p = sub.add_parser(name, help="run one controller" if name == "run" else "run both and draw them side by side")
        p.add_argument("name", help="scenario name or TOML file")
        if name == "run":
            p.add_argument("--controller", choices=ControllerKind.names(), default=None)
        p.add_argument("--estimator", choices=EstimatorMode.names(), default=None)
        p.add_argument("--rate", type=types.control_rate_hz, default=None,
                       help="control rate in Hz (= the sensor rate), 1 to 20000 (default: the scenario's)")
        p.add_argument("--duration", type=types.duration, default=None,
                       help="seconds after release, above 0 (default: the scenario's)")
        p.add_argument("--seed", type=types.seed, default=1, help="the sensor noise seed, 0 to 2^31 - 1")
        p.add_argument("--kinematics", choices=Kinematics.names(), default=None,
                       help="override the scenario's: the paper's simplification or rigid-body quaternions")
        p.add_argument("--link-loss", type=types.loss_share, default=None, metavar="P",
                       help="the simulator link loses this share of the datagrams (0 to below 1), each direction "
                            "(lockstep: resent, the run is the same)")
        p.add_argument("--link-delay-ms", type=types.delay_ms, default=None, metavar="D",
                       help="the simulator link delays every datagram this long, each direction (in wall time)")
        p.add_argument("--out", default=None, help="output folder (default runs/NAME-CONTROLLER-ESTIMATOR)")
        p.add_argument("--quiet", action="store_true", help="no progress line")
        if name == "compare":
            from vtav.viewing import add_viewer_options

            p.add_argument("--view", action="store_true",
                           help="also open both runs side by side in Rerun (the [view] extra; docs/viewing.md)")
            add_viewer_options(p, "with --view: write both runs to FILE.rrd instead of showing them")
    return ap


def _scenario(argv: list[str]) -> int:
    from plumbing.arguments import PathRefused
    from protocols.kinds import ControllerKind

    a = scenario_parser().parse_args(argv)
    from gcs.view import ViewerMissing
    from plumbing.schema import ConfigError
    from vtav.runner.run import RunError, RunSpec, load_scenario, run
    from vtav.viewing import ViewRefused

    if a.cmd == "list":
        from plumbing.scenarios import available

        for n in available():
            try:
                _, sim_cfg, ap_cfg, meta = load_scenario(n)
                d = sim_cfg.duration_s
                dur = f"sac {d['sac']:g} s / pid {d['pid']:g} s" if d["sac"] > 0 else "until stopped"
                print(f"{n:12s} {meta.get('description', '')}  [{dur}]")
            except (ConfigError, FileNotFoundError) as e:
                print(f"{n:12s} INVALID: {e}")
        return 0
    try:
        if a.cmd == "compare" and (a.view or a.web or a.save):
            from vtav.viewing import ready_to_show

            ready_to_show(a.save, a.web, a.web_port, a.port)  # the extra, the file or the display, before they fly
        if a.cmd == "run":
            m = run(RunSpec(a.name, a.controller, a.estimator, a.rate, a.duration, a.seed,
                            Path(a.out) if a.out else None, progress=not a.quiet, kinematics=a.kinematics,
                            link_loss=a.link_loss, link_delay_ms=a.link_delay_ms))
            _report(m)
            return 0
        results = []
        for c in ControllerKind:
            out = Path(a.out) / c if a.out else None
            results.append(run(RunSpec(a.name, c, a.estimator, a.rate, a.duration, a.seed, out,
                                       progress=not a.quiet, kinematics=a.kinematics,
                                       link_loss=a.link_loss, link_delay_ms=a.link_delay_ms)))
            _report(results[-1])
        from protocols.columnlog import read_log
        from vtav.runner.figures import plot_runs

        cols = []
        for m in results:
            d = Path(m["_out"])
            ap_res = json.loads((d / "autopilot.json").read_text())
            cols.append((f"{m['controller'].upper()}: {m['outcome']}", read_log(d / "simulator"),
                         read_log(d / "autopilot"), tuple(ap_res["trim_rad_s"])))
        from plumbing.arguments import output_dir

        target = output_dir(a.out or "runs")
        png = plot_runs(cols, target / f"{results[0]['scenario']}-compare.png",
                        f"scenario {results[0]['scenario']}: proposed (SAC) vs PID")
        print(f"figure: {png}")
        if a.view or a.web or a.save:
            from vtav.viewing import load_runs, show

            return show(load_runs([m["_out"] for m in results], [m["controller"] for m in results]), a.web, a.save,
                        a.web_port, a.port)
        return 0
    except (ConfigError, FileNotFoundError, RunError, PathRefused, ViewRefused, ViewerMissing) as e:
        print(f"vtav scenario: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vtav scenario: interrupted; both processes stopped", file=sys.stderr)
        return 130


def _report(m: dict) -> None:
    st = m["settling_time_s"]
    gm = m["gain_max"]
    kmax = f"{max(gm.values()):.0f}" if gm else "-"
    print(f"{m['scenario']} {m['controller']}/{m['estimator']}: {m['outcome']}"
          f"{' (' + m['_reason'] + ')' if m.get('_reason') else ''}; settling "
          f"{'never' if st is None else f'{st:.2f} s'}; max |roll| {m['max_abs_roll_rad']:.3g}, max |pitch| "
          f"{m['max_abs_pitch_rad']:.3g} rad; K max {kmax}; "
          f"{m['cycles']} cycles in {m['wall_time_s']:.1f} s{_fixed_cost(m)}; results in {m['_out']}")


def _fixed_cost(m: dict) -> str:
    """`` (fixed cost 1.35 s cold: start 1.10 + stop 0.25, against 2.20 s of stepping)`` of a run's metrics."""
    f = m.get("fixed_cost_s") or {}
    if f.get("stepping") is None:
        return ""
    start, stop = f["start"], f["stop"]
    return (f" (fixed cost {start + stop:.2f} s {'warm' if m.get('_warm') else 'cold'}: start {start:.2f} + stop "
            f"{stop:.2f}, against {f['stepping']:.2f} s of stepping)")


def log_parser() -> argparse.ArgumentParser:
    """``vtav log export | view``."""
    from plumbing import arguments as types
    from vtav.viewing import add_parsers

    ap = types.ArgumentParser(prog="vtav log", description="The logs of a run (NAME.parquet/ datasets): exported, "
                                                           "or opened in a viewer (docs/viewing.md).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("export", help="write the column logs of RUN as CSV (default), or for the viewers")
    ex.add_argument("run", help="the run's folder (a --log-dir or --out), or one of its logs (RUN/NAME.parquet)")
    ex.add_argument("--csv", action="store_true", help="each log as NAME.csv (the default when no format is given)")
    ex.add_argument("--rrd", action="store_true", help="the run as a Rerun recording, RUN_NAME.rrd (the [view] extra)")
    ex.add_argument("--mcap", action="store_true",
                    help="the run as MCAP for Foxglove, Lichtblick and PlotJuggler, RUN_NAME.mcap (the [view] extra)")
    ex.add_argument("--parquet", action="store_true",
                    help="each log as one flat table with a time column, NAME.flat.parquet (PlotJuggler)")
    ex.add_argument("--out", default=None,
                    help="the folder to write to, made with its parents (default: the run's folder)")
    add_parsers(sub)
    return ap


def run_logs(path: str | Path) -> tuple[list[Path], Path]:
    """The column logs (``NAME.parquet/``) that ``path`` names, and the run's folder: a run's folder (all its
    logs), one of its logs (``RUN/NAME.parquet``), or a log's stem (``RUN/NAME``); FileNotFoundError saying
    what is there otherwise."""
    from gcs.view.runlog import shown
    from protocols.columnlog import log_dir

    p = Path(path)
    try:
        one = log_dir(p) if p.name else p
        if one.is_dir() and (one / "_columns.json").exists():
            return [one], one.parent
        if p.is_dir():
            logs = sorted(d for d in p.glob("*.parquet") if d.is_dir())
            if logs:
                return logs, p
            raise FileNotFoundError(f"no column log (NAME.parquet/) in {shown(p)}")
    except (OSError, ValueError) as e:  # a name the system refuses: too long, a NUL in it
        if isinstance(e, FileNotFoundError):
            raise
        raise FileNotFoundError(f"{shown(path)}: not a path to a run ({getattr(e, 'strerror', None) or e}); "
                                "accepted: a run's folder or RUN/NAME.parquet") from None
    raise FileNotFoundError(f"{shown(p)}: no such run folder or log (a run's folder or RUN/NAME.parquet is "
                            "accepted)")


def _log(argv: list[str]) -> int:
    """``vtav log export RUN [--csv] [--rrd] [--mcap] [--parquet] [--out DIR]`` and ``vtav log view RUN ...``."""
    from gcs.view import ViewerMissing
    from gcs.view.runlog import NotARun
    from plumbing.arguments import PathRefused, output_dir
    from protocols.columnlog import read_log
    from vtav.viewing import ViewRefused, export, view

    args = log_parser().parse_args(argv)
    try:
        if args.cmd == "view":
            return view(args)
        logs, run = run_logs(args.run)
        out = output_dir(args.out or run)
        viewers = args.rrd or args.mcap or args.parquet
        if viewers:
            export(args, args.run, out)
        if args.csv or not viewers:
            for d in logs:
                name = d.name[: -len(".parquet")]
                df = read_log(d)
                df.to_csv(out / f"{name}.csv", index=False, float_format="%.17g")
                print(f"{out / (name + '.csv')}: {len(df)} rows, {len(df.columns)} columns")
    except (FileNotFoundError, NotARun, PathRefused, ViewRefused, ViewerMissing) as e:
        print(f"vtav log: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a write that fails where the folder could be made (the disk full)
        print(f"vtav log: cannot write {e.filename or getattr(args, 'out', None) or getattr(args, 'save', None)}: "
              f"{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vtav log: interrupted", file=sys.stderr)
        return 130
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = {"sim": "the physics process", "autopilot": "the autopilot process",
            "scenario": "run the paper's scenarios (list, run, compare)",
            "test": "run the scenario files' [expect] and judge them (exit 1 when any is not met; JUnit)",
            "sweep": "campaigns of runs over axes, locally or on a Dask cluster (run, plot, table)",
            "sitl": "the full stack in real time, hovering", "gcs": "the zenoh ground station",
            "log": "the logs of a run (export: CSV, Rerun, MCAP, Parquet; view in Rerun)",
            "router": "a zenoh router with the rules of a secure stack"}
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in cmds:
        print("usage: vtav {sim,autopilot,scenario,test,sweep,sitl,gcs,log,router} ...\n")
        for k, v in cmds.items():
            print(f"  {k:10s} {v}")
        return 0 if (argv and argv[0] in ("-h", "--help")) else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "sim":
        from simulator.app import main as sim_main

        return sim_main(rest)
    if cmd == "autopilot":
        from autopilot.app import main as ap_main

        return ap_main(rest)
    if cmd == "scenario":
        return _scenario(rest)
    if cmd == "test":
        from vtav.testing.cli import main as test_main

        return test_main(rest)
    if cmd == "sweep":
        from vtav.sweep.cli import main as sweep_main

        return sweep_main(rest)
    if cmd == "log":
        return _log(rest)
    if cmd == "router":
        from vtav.runner.router import main as router_main

        return router_main(rest)
    if cmd == "sitl":
        from vtav.runner.sitl import main as sitl_main

        return sitl_main(rest)
    from gcs.cli import main as gcs_main

    return gcs_main(rest)


if __name__ == "__main__":
    sys.exit(main())
