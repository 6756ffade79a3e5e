"""`vtav gcs`: the zenoh ground station on the command line (built on gcs.client).

Exit status: 0 acknowledged, 1 refused (by the vehicle or by the GCS's own check), 2 bad usage (a number or a
path the command line cannot take, refused before connecting; or unusable secrets), 3 no vehicle (or several and
no --vehicle; with --secrets also: authentication failed), 4 timeout, 5 no reply to a secure session (not
authorised for its role, or the vehicle is gone), 130 interrupted.

A secure stack (`vtav sitl --secure`) is reached with --secrets DIR (or VTAV_ZENOH_SECRETS) and --role
(or VTAV_ZENOH_ROLE); the default endpoint is then tls/127.0.0.1:7447 (docs/security.md).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from gcs.view import ViewerMissing
from plumbing import arguments as types
from plumbing.zenoh_security import ROLES, SecretsError
from plumbing.zenoh_session import DEFAULT_CONNECT, DEFAULT_TLS_CONNECT, EndpointError
from protocols.addresses import Instance
from protocols.kinds import ControllerKind

SECRETS_ENV = "VTAV_ZENOH_SECRETS"  # the secrets directory (or one role's credential) when --secrets is not given
ROLE_ENV = "VTAV_ZENOH_ROLE"  # the role when --role is not given

S = argparse.SUPPRESS


def _common() -> argparse.ArgumentParser:
    c = argparse.ArgumentParser(add_help=False)
    c.add_argument("--connect", action="append", default=S, metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable, or comma-separated; default "
                        f"{DEFAULT_CONNECT}, where a local `vtav sitl` listens, or {DEFAULT_TLS_CONNECT} with "
                        "--secrets)")
    c.add_argument("--secrets", default=S, metavar="DIR",
                   help=f"a secure session with the credentials of `vtav sitl --secure` (default ${SECRETS_ENV}): "
                        "its secrets directory, or a copy of one role's directory")
    c.add_argument("--role", choices=ROLES, default=S,
                   help=f"the credential's role (default ${ROLE_ENV}, else the one the directory holds, else "
                        "operator)")
    c.add_argument("--vehicle", default=S, metavar="ID",
                   help="vehicle id (optional while one vehicle is alive)")
    c.add_argument("--timeout", type=types.timeout, default=S, metavar="S",
                   help="reply timeout in seconds, above 0 (default 3)")
    c.add_argument("--json", action="store_true", default=S, help="machine-readable output")
    return c


def build_parser() -> argparse.ArgumentParser:
    common = _common()
    ap = types.ArgumentParser(prog="vtav gcs", parents=[common], description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def add(name, help_text):
        return sub.add_parser(name, parents=[common], help=help_text, description=help_text)

    add("list", "the vehicles alive, with their status")
    add("status", "the status of one vehicle")
    w = add("watch", "a live table of one vehicle (--count N --json: N telemetry samples as JSON lines)")
    w.add_argument("--count", type=types.count, default=None,
                   help="stop after drawing the table N times (at 10 Hz, each with the newest sample); with "
                        "--json after N telemetry samples (N from 1; default: until Ctrl-C)")
    ev = add("events", "the autopilot's events as they happen: its output lines, parameter changes, arming, "
                       "the flight mode, failsafes, the bound of K (--json: as JSON lines)")
    ev.add_argument("--count", type=types.count, default=None, help="stop after N events (N from 1; default: "
                                                                   "until Ctrl-C)")
    ev.add_argument("--duration", type=types.duration, default=None, metavar="S",
                    help="seconds, above 0 (default: until Ctrl-C)")
    vw = add("view", "a live view of the vehicle (or of all, side by side) in Rerun: the body in 3D, the plots, "
                     "the events (needs the viewer extra: pip install '.[view]')")
    vw.add_argument("--all", action="store_true", help="every vehicle alive, each added as it appears")
    vw.add_argument("--web", action="store_true",
                    help="serve Rerun's web viewer on 127.0.0.1 (ports 9090+I and 9876+I) and print its address")
    vw.add_argument("--save", default=None, metavar="FILE.rrd",
                    help="record the same to FILE.rrd (complete however the command ends); without --web: "
                         "only that, no viewer")
    vw.add_argument("--duration", type=types.duration, default=None, metavar="S",
                    help="seconds, above 0 (default: until Ctrl-C)")
    vw.add_argument("--instance", type=types.instance, default=0, metavar="I",
                    help="the instance the viewer's ports derive from (default 0), so that two stacks' viewers "
                         "do not collide; it also picks the default --connect, where that instance listens")
    p = add("param", "list, get or set parameters")
    psub = p.add_subparsers(dest="op", required=True, metavar="OP")
    pl = psub.add_parser("list", parents=[common], help="all parameters with value, range and unit")
    pl.add_argument("prefix", nargs="?", default="", help="only names starting with this (e.g. SAC_)")
    pg = psub.add_parser("get", parents=[common], help="one parameter")
    pg.add_argument("name")
    ps = psub.add_parser("set", parents=[common], help="set one parameter (checked here and by the vehicle)")
    ps.add_argument("name")
    ps.add_argument("value", type=types.param_value,
                    help="a finite number (negative ones too: -0.5, -1e-3); the vehicle checks its range")
    sp = add("setpoint", "attitude (and height) setpoint")
    sp.add_argument("--roll-deg", type=types.angle_deg, default=None, help="degrees, finite")
    sp.add_argument("--pitch-deg", type=types.angle_deg, default=None, help="degrees, finite")
    sp.add_argument("--height-m", type=types.height_m, default=None,
                    help="metres above home, finite; needs height hold (HGT_HOLD_EN = 1); the vehicle takes "
                         "0 < H <= its ceiling NAV_HGT_MAX and refuses others with the reason")
    add("arm", "arm (refused, with the reason, when a pre-arm check fails)")
    d = add("disarm", "disarm (refused in the air: land first, or --force)")
    d.add_argument("--force", action="store_true", help="disarm even in the air: the rotors stop at once")
    add("land", "land where the vehicle is: descend at NAV_LAND_SPEED, then disarm (needs HGT_HOLD_EN = 1)")
    tk = add("takeoff", "take off from the ground (armed, HGT_HOLD_EN = 1) and hold a height")
    tk.add_argument("--height-m", type=types.climb_height_m, default=None,
                    help="metres above home, above 0, at most the vehicle's ceiling NAV_HGT_MAX (default "
                         "NAV_TKO_HGT)")
    c = add("controller", "select the attitude law")
    c.add_argument("kind", choices=ControllerKind.names())
    add("reset-adaptation", "reset the adaptive controller's state (K back to K(0))")
    fl = add("fault", "the simulator's faults: list, inject, clear (docs/simulator.md)")
    fsub = fl.add_subparsers(dest="op", required=True, metavar="OP")
    fsub.add_parser("list", parents=[common], help="the faults, their arguments and ranges, and the active ones")
    fi = fsub.add_parser("inject", parents=[common], help="inject a fault, e.g. fan_thrust fan=1 scale=0.7")
    fi.add_argument("name")
    fi.add_argument("args", nargs="*", metavar="KEY=VALUE")
    fi.add_argument("--duration", type=types.duration, default=None, metavar="S",
                    help="seconds, above 0 (default: until cleared)")
    fc = fsub.add_parser("clear", parents=[common], help="end an active fault (default: every one)")
    fc.add_argument("name", nargs="?", default=None)
    r = add("record", "record telemetry to FILE (.csv or .jsonl)")
    r.add_argument("file", help="the file to write; its folder is made with its parents")
    r.add_argument("--duration", type=types.duration, default=None, metavar="S",
                   help="seconds, above 0 (default: until Ctrl-C)")
    r.add_argument("--count", type=types.count, default=None, help="stop after N samples (N from 1)")
    pt = add("plot", "draw a recorded file to a PNG")
    pt.add_argument("file")
    pt.add_argument("-o", "--output", required=True, metavar="PNG")
    return ap


def _view_checks(args) -> None:
    """``vtav gcs view``'s usage checked before anything connects: --vehicle or --all, the viewer extra
    installed (ViewerMissing), a --save that is a writable .rrd file (PathRefused)."""
    from gcs.view import require

    if args.all and getattr(args, "vehicle", None):
        raise types.PathRefused("--all and --vehicle contradict each other; give one of them")
    require("rerun")
    if args.save is not None:
        from pathlib import Path

        if Path(args.save).suffix.lower() != ".rrd":
            raise types.PathRefused(f"--save {args.save}: suffix {Path(args.save).suffix or '(none)'!r} is not "
                                    "accepted; accepted: .rrd")
        args.save = types.output_file(args.save)


def _fault(cl, args, as_json: bool) -> int:
    """``vtav gcs fault list|inject|clear``: acknowledged (0) or refused with the simulator's reason (1)."""
    from gcs.client import Refused
    from protocols import zenoh_keys as zk

    if args.op == "list":
        res = cl.faults()
        def arg(a: dict) -> str:
            default = "" if a["default"] is None else f"({a['default']:g})"
            return f"{a['name']}=[{a['min']:g}..{a['max']:g}]{a['unit']}{default}"

        lines = [f"{f['name']:20s} {f['group']:9s} " + (" ".join(arg(a) for a in f["args"]) or "-")
                 for f in res["faults"]]
        lines += [f"active: {e['fault']} {e['args']} since t={e['start_s']:.3f} s (step {e['start_step']})"
                  for e in res["active"]] or ["active: none"]
        _emit(as_json, res, "\n".join(lines))
        return 0
    if args.op == "inject":
        try:
            fargs = zk.parse_fault_args(args.args)
        except zk.PayloadError as e:
            raise Refused(f"{e} (checked by the GCS; nothing was sent)") from None
        res = cl.inject_fault(args.name, fargs, args.duration)
        until = "until cleared" if res.get("until_s") is None else f"until t={res['until_s']:.3f} s"
        _emit(as_json, res, f"{cl.vehicle}: fault {res['fault']} injected at t={res['t_s']:.3f} s (step "
                            f"{res['step']}), {until}")
        return 0
    res = cl.clear_fault(args.name)
    _emit(as_json, res, f"{cl.vehicle}: cleared {', '.join(res['cleared']) or 'nothing (no such fault active)'} at "
                        f"t={res['t_s']:.3f} s (step {res['step']})")
    return 0


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.6g}"
    return str(x)


def _mavlink_line(m: dict | None) -> str:
    """The status's ``mavlink`` field in one line: where the link sends, whether it signs, what it refused."""
    if not isinstance(m, dict):
        return "off"
    signing = "signed" if m.get("signed") else (
        "UNSIGNED (--mavlink-unsigned)" if m.get("unsigned_asked") else "unsigned")
    return (f"{m.get('url')} {signing}; unsigned refused {m.get('unsigned_refused')}, messages in "
            f"{m.get('messages_in')}, dropped {m.get('dropped')}, commands refused {m.get('commands_refused')}, "
            f"parameter sets refused {m.get('param_sets_refused')}")


def _print_param(e: dict) -> None:
    unit = f" {e['unit']}" if e.get("unit") else ""
    print(f"{e['name']} = {_fmt(e['value'])}{unit}   ({e['type']}, {_fmt(e['min'])} .. {_fmt(e['max'])}, "
          f"default {_fmt(e['default'])}) {e.get('description', '')}")


def _emit(as_json: bool, obj, text: str | None = None) -> None:
    if as_json:
        print(json.dumps(obj))
    elif text is not None:
        print(text)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    as_json = getattr(args, "json", False)
    try:
        return _run(args, as_json)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `vtav gcs watch --json | head`: the reader has had enough
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except (EndpointError, SecretsError, types.PathRefused, ViewerMissing) as e:
        print(f"vtav gcs: {e}", file=sys.stderr)
        _emit(as_json, {"ok": False, "error": str(e)})
        return 2
    except Exception as e:
        from gcs.client import GcsError

        if not isinstance(e, GcsError):
            raise
        print(f"vtav gcs: {'refused: ' if e.exit_code == 1 else ''}{e}", file=sys.stderr)
        _emit(as_json, {"ok": False, "error": str(e), "exit_code": e.exit_code})
        return e.exit_code


def _run(args, as_json: bool) -> int:
    if args.cmd == "plot":
        from gcs.plot import plot

        out = plot(args.file, types.output_file(args.output))
        _emit(as_json, {"ok": True, "png": str(out)}, f"figure: {out}")
        return 0
    if args.cmd == "record":
        from gcs.record import file_format

        file_format(args.file)  # refuse a bad suffix, and a file that cannot be written, before connecting
        types.output_file(args.file)
    if args.cmd == "view":
        _view_checks(args)
    from gcs.client import Client

    secrets = getattr(args, "secrets", None) or os.environ.get(SECRETS_ENV) or None
    role = getattr(args, "role", None) or os.environ.get(ROLE_ENV) or None
    if role is not None and secrets is None:
        raise SecretsError(f"--role {role} needs the credentials: give --secrets DIR (or ${SECRETS_ENV})")
    connect = getattr(args, "connect", None) or [DEFAULT_TLS_CONNECT if secrets else DEFAULT_CONNECT]
    if args.cmd == "view" and not getattr(args, "connect", None):
        connect = [Instance(args.instance).zenoh_listen(tls=bool(secrets))]
    with Client(connect, vehicle=getattr(args, "vehicle", None), timeout=getattr(args, "timeout", 3.0),
                secrets=secrets, role=role) as cl:
        return _command(cl, args, as_json)


def _command(cl, args, as_json: bool) -> int:
    from gcs.client import NoVehicle

    cmd = args.cmd
    if cmd == "list":
        alive = cl.vehicles()
        if not alive:
            hint = "" if cl.credential else "; a secure stack (--secure) needs --secrets DIR"
            raise NoVehicle(f"no vehicle alive via {', '.join(cl.connect)} (is `vtav sitl` running?{hint})")
        st = cl.statuses()
        rows = [{"vehicle": v, "status": st.get(v)} for v in alive]
        if as_json:
            print(json.dumps(rows))
        for r in rows if not as_json else []:
            s = r["status"] or {}
            fs = ", ".join(s.get("failsafe") or []) or "none"
            print(f"{r['vehicle']:12s} {'ARMED' if s.get('armed') else 'disarmed':9s} phase "
                  f"{s.get('phase', '?'):9s} controller {s.get('controller', '?'):4s} failsafe "
                  f"{fs:10s} link {'ok' if s.get('link_ok') else 'LOST'}")
        return 0
    if cmd == "status":
        s = cl.status()
        shown = {k: _mavlink_line(v) if k == "mavlink" else _fmt(v) for k, v in s.items()}
        _emit(as_json, s, "\n".join(f"{k:18s} {v}" for k, v in shown.items()))
        return 0
    if cmd == "watch":
        from gcs.watch import watch_json, watch_table

        (watch_json if as_json else watch_table)(cl, args.count)
        return 0
    if cmd == "events":
        from gcs.events import print_events

        print_events(cl, args.count, args.duration, as_json)
        return 0
    if cmd == "view":
        from gcs.view.live import ViewError, view

        try:
            shown = view(cl, all_vehicles=args.all, web=args.web, save=args.save, duration=args.duration,
                         instance=Instance(args.instance), say=lambda s: print(s, flush=True))
        except ViewError as e:
            print(f"vtav gcs view: {e}", file=sys.stderr)
            _emit(as_json, {"ok": False, "error": str(e)})
            return 2
        _emit(as_json, {"ok": True, **shown}, f"shown: {', '.join(shown['vehicles']) or 'no vehicle'}; telemetry "
              f"{shown['telemetry']}, events {shown['events']}, simulator events {shown['sim_events']}")
        return 0
    if cmd == "param":
        if args.op == "list":
            entries = [e for e in cl.params() if e["name"].startswith(args.prefix.upper())]
            if as_json:
                print(json.dumps(entries))
            else:
                for e in entries:
                    _print_param(e)
            return 0
        if args.op == "get":
            e = cl.get_param(args.name)
            _emit(as_json, e)
            if not as_json:
                _print_param(e)
            return 0
        e = cl.set_param(args.name, args.value)
        _emit(as_json, e, f"{cl.vehicle}: {e['name']} {_fmt(e['old'])} -> {_fmt(e['value'])}")
        return 0
    if cmd == "setpoint":
        vals = {"roll_rad": args.roll_deg, "pitch_rad": args.pitch_deg}
        vals = {k: math.radians(v) for k, v in vals.items() if v is not None}
        if args.height_m is not None:
            vals["height_m"] = args.height_m
        if not vals:
            print("vtav gcs setpoint: give --roll-deg, --pitch-deg and/or --height-m", file=sys.stderr)
            return 2
        res = cl.setpoint(**vals)
        h = res.get("height_m")
        _emit(as_json, {"ok": True, "vehicle": cl.vehicle, "command": "setpoint", "result": res},
              f"{cl.vehicle}: setpoint roll {math.degrees(res['roll_rad']):+.2f} deg, pitch "
              f"{math.degrees(res['pitch_rad']):+.2f} deg, height {'-' if h is None else f'{h:.2f} m'}")
        return 0
    if cmd in ("arm", "disarm", "reset-adaptation", "controller", "land", "takeoff"):
        if cmd == "controller":
            res = cl.controller(args.kind)
            text = f"{cl.vehicle}: controller {res}"
        elif cmd == "disarm":
            res = cl.disarm(force=args.force)
            text = f"{cl.vehicle}: disarmed{' (forced)' if args.force else ''}"
        elif cmd in ("land", "takeoff"):
            res = cl.land() if cmd == "land" else cl.takeoff(args.height_m)
            text = f"{cl.vehicle}: {cmd}: flight mode {res}"
        else:
            res = getattr(cl, cmd.replace("-", "_"))()
            text = f"{cl.vehicle}: {({'arm': 'armed', 'disarm': 'disarmed'}).get(cmd, 'adaptation reset')}"
        _emit(as_json, {"ok": True, "vehicle": cl.vehicle, "command": cmd, "result": res}, text)
        return 0
    if cmd == "fault":
        return _fault(cl, args, as_json)
    if cmd == "record":
        from gcs.record import record

        n = record(cl, args.file, duration=args.duration, count=args.count)
        _emit(as_json, {"ok": n > 0, "file": args.file, "samples": n},
              f"recorded {n} telemetry samples of {cl.vehicle} to {args.file}")
        if n == 0:
            raise NoVehicle(f"no telemetry from {cl.vehicle} was recorded")
        return 0
    raise AssertionError(cmd)
