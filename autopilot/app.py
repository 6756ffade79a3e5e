"""The autopilot process: wires the simulator link, the control loop, parameters, the flight log, and the
ground-station interfaces (zenoh, MAVLink) around the core."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from autopilot import config as apconfig
from autopilot.core import REALTIME_DELAY_SAMPLES, Autopilot
from autopilot.flightlog import open_flight_log
from autopilot.loop import ControlLoop
from autopilot.params import PARAMS, ParamError, ParamStore
from autopilot.params.binding import bind
from autopilot.params.saved import ParamSaver, set_aside, start_values
from plumbing import arguments as types
from plumbing import logbudget, scheduling, thread_cpu
from plumbing.loop_gaps import gaps_text
from plumbing.run_settings import parse_home
from plumbing.run_settings import resolve as resolve_run_settings
from plumbing.scenarios import resolve_scenario
from plumbing.schema import ConfigError
from protocols.addresses import AUTOPILOT_COMPONENT_ID, Instance
from protocols.kinds import ControllerKind, EstimatorMode, ExitCode, ExitReason, Kinematics, crash_reason
from protocols.mavlink_link import MavlinkLink, TlogWriter, load_signing_key

#: Lockstep: seconds without sensor data before the autopilot takes its simulator for gone (as the simulator's
#: own --give-up for a silent autopilot).
GIVE_UP_S = 10.0


def build_parser() -> argparse.ArgumentParser:
    ap = types.ArgumentParser(prog="vtav autopilot", description="The autopilot process (MAVLink over UDP).")
    ap.add_argument("--scenario", default="hover", help="scenario name or TOML file (its [autopilot] table)")
    ap.add_argument("--controller", choices=ControllerKind.names(), default=None, help="override the scenario's")
    ap.add_argument("--estimator", choices=EstimatorMode.names(), default=None, help="override the scenario's")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--give-up", type=types.seconds(zero="never"), default=GIVE_UP_S, metavar="S",
                    help=f"lockstep: exit (code {int(ExitCode.SIMULATOR_LOST)}) after S seconds without sensor data "
                         f"once they came, as a simulator killed before its end (default {GIVE_UP_S:g}; 0: never)")
    scheduling.add_argument(ap)
    ap.add_argument("--rate", type=types.control_rate_hz, default=None,
                    help="control rate in Hz, 1 to 20000 (default: the scenario's sensor rate)")
    ap.add_argument("--instance", type=types.instance, default=0, help="0 to 99: its ports and system id")
    ap.add_argument("--connect", default=None, help="simulator link (default udpout:127.0.0.1:4560+instance)")
    ap.add_argument("--params-file", default=None, help="persist parameters here (JSON, written atomically)")
    ap.add_argument("--param", action="append", type=types.assignment, default=[], metavar="NAME=VALUE",
                    help="set a parameter for this session (a finite number; repeatable)")
    ap.add_argument("--log-dir", default=None,
                    help="write autopilot.parquet/, autopilot.tlog (simulator link), gcs.tlog (GCS link) and "
                         "autopilot.json here")
    logbudget.add_arguments(ap)
    ap.add_argument("--vehicle-id", default=None, help="zenoh vehicle id (default v<instance>)")
    ap.add_argument("--zenoh", default=None, metavar="ENDPOINT",
                    help="zenoh listen endpoint (default tcp/127.0.0.1:7447+instance); 'off' disables")
    ap.add_argument("--zenoh-connect", default=None, metavar="ENDPOINT",
                    help="connect to a zenoh router (or peer); then listen only where --zenoh says")
    ap.add_argument("--zenoh-required", action="store_true",
                    help="exit (code 2) when the zenoh interface cannot start, instead of flying without it")
    ap.add_argument("--zenoh-secrets", default=None, metavar="DIR",
                    help="secure zenoh: TLS with client certificates, user/password and access control by role, "
                         "with the secrets in DIR (made by `vtav sitl --secure`); the listener is then "
                         "tls/127.0.0.1:7447+instance by default (docs/security.md)")
    ap.add_argument("--insecure", action="store_true",
                    help="accept a zenoh endpoint that is not loopback without --zenoh-secrets (anyone who "
                         "reaches it commands the vehicle)")
    ap.add_argument("--gcs-link", default=None,
                    help="MAVLink GCS link (default udpout:127.0.0.1:14550+instance); 'off' disables")
    ap.add_argument("--signing-key", default=None, help="file with a 32-byte key: sign and require signing")
    ap.add_argument("--mavlink-unsigned", action="store_true",
                    help="with --zenoh-secrets: run the MAVLink GCS link unsigned (otherwise signed with the key "
                         "of the secrets, docs/security.md): anyone who reaches it commands the vehicle, except a "
                         "forced disarm in flight")
    ap.add_argument("--health-file", default=None, metavar="PATH",
                    help="rewrite this JSON file every second (for `python -m autopilot.health PATH`)")
    ap.add_argument("--kinematics", choices=Kinematics.names(), default=None,
                    help="the simulator's kinematics, which the estimator follows (default: the scenario's "
                         "[simulator] kinematics, else quaternion)")
    ap.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                    help="the ground under the start point, the origin of the local frame (the runners give the "
                         "scenario's); default: the first GPS fix (or ground-truth position)")
    ap.add_argument("--no-ground", action="store_true",
                    help="the simulator has no ground (the paper's free falls): the vehicle is never landed")
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    say = (lambda s: None) if args.quiet else (lambda s: print(f"[autopilot] {s}", flush=True))
    try:
        path = resolve_scenario(args.scenario)
        cfg = apconfig.load(path)
        run = resolve_run_settings(path, rate_hz=args.rate, kinematics=args.kinematics)  # the runners give both
        kinematics, rate = run.kinematics, run.rate_hz
        home = parse_home(args.home) if args.home else run.home  # the runners give it; else the scenario's
        session = dict(args.param)  # --controller and --estimator are CTL_TYPE and EST_MODE of the session's layer
        if args.controller:
            session["CTL_TYPE"] = ControllerKind(args.controller).code
        if args.estimator:
            session["EST_MODE"] = EstimatorMode(args.estimator).code
        delay = 0 if args.mode == "lockstep" else REALTIME_DELAY_SAMPLES
        saved_path = Path(args.params_file) if args.params_file else None
        start = start_values(cfg.params, saved_path, session,
                             lambda v: bind(v, rate_hz=rate, delay_samples=delay, kinematics=kinematics))
        params = ParamStore(PARAMS)
        params.apply_overrides(start.values, source="start")
        log_settings = logbudget.settings_from(args, lockstep=args.mode == "lockstep")
    except (ConfigError, ParamError, FileNotFoundError, ValueError) as e:
        print(f"vtav autopilot: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    notices = [r.text() for r in start.rejected]
    if start.rejected:
        aside = set_aside(saved_path, start.rejected)
        for text in notices:
            say(f"warning: {text} (kept in {aside})")
    if start.converted:
        say(f"{saved_path}: read as the operator changes of a whole-table file; rewritten as changes only")
    inst = Instance(args.instance)
    lockstep = args.mode == "lockstep"
    core = Autopilot(cfg, params, rate, lockstep=lockstep, kinematics=kinematics, home=home,
                     ground=run.ground and not args.no_ground, say=say)
    say = core.tell  # from here on each line said is an event too (autopilot/events.py)
    for text in notices:
        core.add_notice(text)
    problem = check_rate(core, rate)
    if problem:
        level, text = problem
        if level == "refuse":
            print(f"vtav autopilot: {text}", file=sys.stderr)
            return ExitCode.REFUSED
        say(f"warning: {text}")
    try:
        log_dir = types.output_dir(args.log_dir) if args.log_dir else None
    except types.PathRefused as e:
        print(f"vtav autopilot: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    budget = logbudget.LogBudget(log_dir, log_settings, say) if log_dir else None  # the writers find it
    tlog = TlogWriter(str(log_dir / "autopilot.tlog")) if log_dir else None
    try:
        key = load_signing_key(args.signing_key) if args.signing_key else None
        gcs_key = gcs_signing_key(args, key)
    except (OSError, ValueError) as e:
        print(f"vtav autopilot: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    link = MavlinkLink(args.connect or inst.sim_connect(), inst.system_id, AUTOPILOT_COMPONENT_ID,
                       accept_system=inst.system_id, tlog=tlog, signing_key=key)
    flog = open_flight_log(log_dir, log_settings, lambda: (core.command_log.total, core.state()[1]), say) \
        if log_dir else None
    loop = ControlLoop(core, link, log=flog, say=say, give_up_s=args.give_up)
    extras = start_interfaces(args, inst, core, loop, say, gcs_key)
    saver = ParamSaver(saved_path, start, say)
    saver.attach(params)
    if args.health_file:
        from autopilot.health import HealthWriter

        extras.append(HealthWriter(args.health_file, loop, core))

    def _stop(signum, frame):
        loop.stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    # the law and the estimator in force: a saved CTL_TYPE or EST_TYPE may differ from the scenario's
    say(f"{core.controller_kind} controller, {core.status().estimator} estimator, {rate:g} Hz {args.mode}, "
        f"K bound {_k_bound_text(core)}; simulator link {link.url}")
    code = ExitCode.OK
    reason = ExitReason.STOPPED
    sched = scheduling.for_mode(args.mode, args.rt_priority)  # the loop's thread: the links' threads stay normal
    if args.mode == "realtime":
        say(f"real time: the loop runs under {sched}")
    cpu_before = thread_cpu.snapshot()  # each thread's CPU over the loop's run: what the helpers cost it
    try:
        loop.run()
        reason = ExitReason.SIMULATOR_FINISHED if loop.sim_finished else ExitReason.STOPPED_BY_SIGNAL
        if loop.sim_lost:
            reason, code = ExitReason.SIMULATOR_SILENT, ExitCode.SIMULATOR_LOST
    except Exception as e:  # report, flush the log, and exit non-zero
        reason = crash_reason(e)
        say(reason)
        code = ExitCode.CRASHED
        raise
    finally:
        threads = thread_cpu.usage(cpu_before, thread_cpu.snapshot(), loop.stats.cycles)  # all still running
        saver.close()
        for x in extras:
            try:
                x.close()
            except Exception:
                pass
        if flog is not None:
            flog.close()
        result = {"reason": reason, **summary(core), "rate_hz": rate, "scheduling": sched,
                  "loop": loop.stats.snapshot(), "loop_gaps": loop.gaps.snapshot(),
                  "log_rows_dropped": flog.rows_dropped if flog is not None else 0, "link": link.stats.as_dict(),
                  "interfaces": {type(x).__name__: x.stats.as_dict() for x in extras
                                 if hasattr(getattr(x, "stats", None), "as_dict")}, "threads": threads}
        link.close()
        if budget is not None:
            budget.close()
            result["log"] = budget.snapshot()
        if log_dir:
            (log_dir / "autopilot.json").write_text(json.dumps(result, indent=2, default=str))
        say(exit_line(result))
    return code


def exit_line(result: dict) -> str:
    """The loop's last word: its gaps, and what they caused (sensor timeouts, log rows dropped)."""
    return (f"loop gaps: {gaps_text(result['loop_gaps'])}; sensor timeouts "
            f"{result['failsafe_trips_by'].get('sensor_timeout', 0)}, log rows dropped {result['log_rows_dropped']}"
            f", unanswered samples {result['loop']['unanswered_samples']}")


def summary(core: Autopilot) -> dict:
    """What the core says of the run, for autopilot.json."""
    st = core.status()
    return {"controller": st.controller, "estimator": st.estimator, "k_limit": st.k_limit,
            "trim_rad_s": list(st.trim_rad_s), "failsafe_trips": st.failsafe_trips,
            "failsafe_trips_by": st.failsafe_trips_by,
            "commands": [list(c) for c in core.command_log], "commands_dropped": core.command_log.dropped,
            "commands_refused": st.commands_refused,
            "dt_bounded_steps": st.dt_bounded, "cmd_limited_steps": st.cmd_limited, "param_notices": list(st.notices),
            "gain_bound": st.gain_bound}


def _k_bound_text(core: Autopilot) -> str:
    k = core.status().k_max
    return "none (PID only)" if k is None else f"{k:.0f}"


def check_rate(core: Autopilot, rate_hz: float):
    """Refuse a rate at which K(0) is already beyond the discrete stability limit; warn when it is close."""
    st = core.status()
    if st.controller != ControllerKind.SAC or st.k_limit is None:
        return None
    k0 = core.params.get("SAC_K0")
    lim = st.k_limit / max(core.params.get("SAC_KMAX_MRG"), 1e-9)
    if lim <= k0:
        return ("refuse", f"at {rate_hz:g} Hz the sampled loop is unstable for K above {lim:.0f}, "
                f"below K(0) = {k0:g}: raise the rate (1000 Hz is the reference) or lower SAC_K0")
    if lim < 300 and st.lockstep:  # the paper's runs are lockstep; real time flies the hover (K about 70)
        return ("warn", f"at {rate_hz:g} Hz the sampled loop is stable only for K below {lim:.0f}; the "
                f"paper's perturbed cases need K of about 250-300 (use at least 400 Hz in lockstep, 1000 Hz for "
                f"a close match)")
    return None


def zenoh_plan(args, inst) -> tuple[str | None, dict | None, str]:
    """The zenoh listen endpoint, security sections and session mode the options ask for, or SystemExit 2 with
    the reason: a secure interface whose secrets cannot be used is refused, never started plain, and a plain
    one that is not loopback is refused unless --insecure says so. A secure vehicle connected to a router is
    the router's client (a router does not pass a peer's traffic on to the ground stations' peers) and
    listens nowhere: the router's rules are then the ones that judge the ground stations."""
    from plumbing import zenoh_session as zs

    def refuse(text: str):
        print(f"vtav autopilot: {text}", file=sys.stderr)
        raise SystemExit(2)

    secure = args.zenoh_secrets is not None
    listen = args.zenoh or (None if args.zenoh_connect else inst.zenoh_listen(tls=secure))
    try:
        wide = zs.not_loopback(listen, args.zenoh_connect)
    except zs.EndpointError as e:
        refuse(str(e))
    if not secure:
        if wide and not args.insecure:
            refuse(f"zenoh endpoint {', '.join(wide)} is not loopback: anyone who reaches it could arm the vehicle "
                   "and change its gains. Secure it with --zenoh-secrets DIR (TLS, authentication and access "
                   "control; `vtav sitl --secure` makes the secrets; docs/security.md), or give --insecure to "
                   "accept an open interface")
        return listen, None, "peer"
    if args.zenoh_connect and args.zenoh:
        refuse("a secure vehicle either listens for ground stations (--zenoh) or connects to a router "
               "(--zenoh-connect, whose rules judge them), not both")
    from plumbing.zenoh_security import SecretsError, load_vehicle, vehicle_security

    try:
        security = vehicle_security(load_vehicle(args.zenoh_secrets))
        zs.config_dict(listen=listen, connect=args.zenoh_connect, security=security)  # a plain endpoint: refused
    except (SecretsError, zs.EndpointError) as e:
        refuse(f"secure zenoh (--zenoh-secrets): {e}")
    return listen, security, "client" if args.zenoh_connect else "peer"


def gcs_signing_key(args, key: bytes | None) -> bytes | None:
    """The MAVLink GCS link's signing key: ``--signing-key``'s (which signs the simulator link too); else, on a
    secure vehicle (``--zenoh-secrets DIR``), the key of its secrets, unless ``--mavlink-unsigned`` asks for an
    unsigned link; else none. ValueError (a SecretsError) with the reason when the options contradict each other or
    the key is missing."""
    if args.mavlink_unsigned:
        if args.signing_key:
            raise ValueError("--mavlink-unsigned contradicts --signing-key (which signs both links); give one of them")
        if not args.zenoh_secrets:
            raise ValueError("--mavlink-unsigned is for a secure vehicle (--zenoh-secrets DIR), whose MAVLink GCS "
                             "link is otherwise signed")
        return None
    if key is not None or not args.zenoh_secrets or args.gcs_link == "off":
        return key
    from plumbing.zenoh_security import mavlink_key_file

    return load_signing_key(str(mavlink_key_file(args.zenoh_secrets)))


def gcs_link_warning(url: str, signed: bool) -> str | None:
    """A warning for a MAVLink GCS link that leaves the machine unsigned, or None."""
    import ipaddress

    from protocols.mavlink_link import parse_connection

    try:
        kind, host, _port = parse_connection(url)
    except ValueError:
        return None  # the link itself says what is wrong with it
    try:
        local = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        local = False  # a name: it may resolve to any interface
    if local or signed:
        return None
    where = f"listens on {host}" if kind == "udpin" else f"sends to {host}"
    return (f"the MAVLink GCS link {where}, beyond this machine, unsigned: anyone on that network can command "
            "the vehicle; give --signing-key FILE (MAVLink 2 signing, docs/protocol.md)")


def start_interfaces(args, inst, core, loop, say, key) -> list:
    """Zenoh node and MAVLink GCS link, each on its own thread; both optional. With --zenoh-required a zenoh
    interface that cannot start ends the process (SystemExit 2, the reason on stderr) before the loop runs;
    so does a zenoh interface that is not secured as the options say (:func:`zenoh_plan`). ``key``: the GCS link's
    signing key (:func:`gcs_signing_key`)."""
    out = []
    if args.zenoh == "off" and args.zenoh_required:
        print("vtav autopilot: --zenoh-required contradicts --zenoh off; give one of them", file=sys.stderr)
        raise SystemExit(2)
    if args.zenoh == "off" and args.zenoh_secrets:
        print("vtav autopilot: --zenoh-secrets contradicts --zenoh off; give one of them", file=sys.stderr)
        raise SystemExit(2)
    if args.zenoh != "off":
        listen, security, mode = zenoh_plan(args, inst)
        failure = None
        try:
            from autopilot.links.zenoh_node import ZenohNode
        except ImportError as e:
            ZenohNode = None
            failure = f"the zenoh package is not importable ({e})"
        if ZenohNode is not None:
            try:
                out.append(ZenohNode(core, loop, vehicle_id=args.vehicle_id or inst.vehicle_id,
                                     listen=listen, connect=args.zenoh_connect, say=say, security=security,
                                     mode=mode))
            except Exception as e:
                failure = str(e)
                if not args.zenoh_required:
                    say(f"zenoh interface not started: {e}")
        if failure and args.zenoh_required:
            print(f"vtav autopilot: the zenoh interface is required (--zenoh-required) but did not start: "
                  f"{failure}; use --zenoh off to run without it", file=sys.stderr)
            for x in out:
                x.close()
            raise SystemExit(2)
    if args.gcs_link != "off":
        try:
            from autopilot.links.mavlink_gcs.link import GcsLink
        except ImportError:
            GcsLink = None
        if GcsLink is not None:
            url = args.gcs_link or inst.gcs_mavlink()
            warning = gcs_link_warning(url, key is not None)
            if warning:
                say(f"warning: {warning}")
            # its traffic, both ways, as gcs.tlog beside the simulator link's autopilot.tlog
            tlog = str(Path(args.log_dir) / "gcs.tlog") if args.log_dir else None
            try:
                gcs = GcsLink(core, loop, url=url, system_id=inst.system_id, signing_key=key, say=say, tlog=tlog,
                              secure=args.zenoh_secrets is not None, unsigned_asked=args.mavlink_unsigned)
            except Exception as e:
                say(f"MAVLink GCS link not started: {e}")
            else:
                for node in out:  # the zenoh node: its status tells of this link (signed, refused frames)
                    node.mavlink = gcs
                out.append(gcs)
    return out
