"""``vtav sitl``: the full stack in real time as local processes (simulator, autopilot with its zenoh
interface and MAVLink GCS link), armed and hovering until Ctrl-C or the duration, with a live status line.

One stack per instance: before anything starts, the scenario's ``[simulator]`` table is validated (the
autopilot is given the rate and the kinematics the simulator will run with) and the ports the stack listens
on (the simulator's UDP 4560+i, the autopilot's zenoh TCP 7447+i) must be free, else it is refused (exit 2)
with the reason: the scenario's error, or the port and a free instance. The MAVLink GCS link is udpout and
binds nothing. When a process dies, the runner stops the other and says which died and how.

``--lockstep``: the same stack in lockstep, each step waiting for the autopilot's reply, paced at ``--speed``
times real time (default 1): ground stations see a vehicle in real time, and a busy host slows the run down
instead of flying the vehicle on late commands (PX4's lockstep SITL). The SITL tests of the ground stations'
interfaces run so; real time stays the default, and what the real-time tests fly.

``--secure``: the zenoh listener is TLS with client certificates, user/password authentication and access
control by role (docs/security.md), ``tls/127.0.0.1:7447+i`` by default, with the secrets of ``--secrets DIR``
(made there when it holds none); with ``--router ENDPOINT`` the vehicle listens nowhere and connects to that
zenoh router (``vtav router``) as its client, whose rules judge the ground stations. The MAVLink GCS link is then
signed (MAVLink 2 signing with the key of the secrets; ``--mavlink-unsigned`` runs it unsigned, and says so).
Without ``--secure``, a zenoh endpoint that is not loopback is refused unless ``--insecure`` accepts an open
interface."""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from plumbing import arguments as types
from plumbing import scheduling
from plumbing.scenarios import resolve_scenario
from protocols.addresses import Instance
from protocols.kinds import ControllerKind, ExitCode
from simulator import config as simconfig
from vtav.runner.processes import describe_exit, exit_status, stop_all

STATUS = re.compile(r"\[sim\] (\w+) t=\s*([-\d.]+)/\S+ s roll=([-+\d.]+) pitch=([-+\d.]+) z=([-\d.]+) m")
REFUSED = ExitCode.REFUSED  # exit status of a stack refused at start (a bad scenario, its ports are taken)
PROBE_INSTANCES = 20  # how many instances above a busy one are tried for a free one


def port_free(kind: str, host: str, port: int) -> bool:
    """Whether a listener could bind ``host:port`` now. UDP: exclusively, as the simulator binds it. TCP: with
    SO_REUSEADDR, as zenoh's listener binds it, so that the TIME_WAIT connections of a stack that just
    ended do not count, while a socket listening there does."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM if kind == "UDP" else socket.SOCK_STREAM)
    try:
        if kind == "TCP":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _tcp_endpoints(zenoh: str) -> list[tuple[str, int]]:
    """The (host, port) of each ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` (TLS runs on TCP) in a zenoh listen
    endpoint list; others are not probed."""
    out = []
    for ep in zenoh.split(","):
        m = re.fullmatch(r"(?:tcp|tls)/([\w.-]+):(\d+)", ep.strip())
        if m:
            out.append((m.group(1), int(m.group(2))))
    return out


def listen_ports(inst: Instance, zenoh: str | None) -> list[tuple[str, str, int, str]]:
    """What the stack of ``inst`` will listen on: (kind, host, port, what), the simulator first."""
    ports = [("UDP", "127.0.0.1", inst.sim_port, f"the simulator link of instance {inst.index}")]
    if zenoh is None:
        ports.append(("TCP", "127.0.0.1", inst.zenoh_port, f"the zenoh listener of instance {inst.index}"))
    elif zenoh != "off":
        ports += [("TCP", h, p, f"the zenoh listener --zenoh {zenoh}") for h, p in _tcp_endpoints(zenoh)]
    return ports


def busy_port(inst: Instance, zenoh: str | None):
    """The first of the stack's listening ports that is taken, or None when all are free."""
    for kind, host, port, what in listen_ports(inst, zenoh):
        if not port_free(kind, host, port):
            return kind, host, port, what
    return None


def free_instance(after: int, zenoh: str | None) -> int | None:
    """The first instance above ``after`` (within PROBE_INSTANCES) whose ports are all free; an explicit zenoh
    endpoint does not move with the instance, so only the instance's own ports are probed then."""
    own = zenoh if zenoh in (None, "off") else "off"
    for i in range(after + 1, min(after + PROBE_INSTANCES, 99) + 1):
        if busy_port(Instance(i), own) is None:
            return i
    return None


def refusal(inst: Instance, zenoh: str | None) -> str | None:
    """Why the stack of ``inst`` cannot start here (a port it listens on is taken), or None."""
    busy = busy_port(inst, zenoh)
    if busy is None:
        return None
    kind, host, port, what = busy
    text = f"{kind} port {port} ({what}) is in use"
    if zenoh is not None and kind == "TCP":  # an explicit endpoint: the instance does not move it
        return f"{text}; choose another with --zenoh ENDPOINT, or run without zenoh with --zenoh off"
    text += f" (another stack on instance {inst.index}?)"
    free = free_instance(inst.index, zenoh)
    if free is None:
        last = min(inst.index + PROBE_INSTANCES, 99)
        tried = f"no instance in {inst.index + 1}..{last} is free either" if last > inst.index else \
            "there is no instance above 99"
        return f"{text}; {tried}: stop the other stack, or choose a lower instance with --instance N"
    hint = f"; choose a free instance with --instance N, e.g. --instance {free} (the first free one)"
    if kind == "TCP":
        hint += ", or run without zenoh with --zenoh off"
    return text + hint


def commands(a: argparse.Namespace, out: Path, sim_cfg: simconfig.SimConfig) -> tuple[list[str], list[str]]:
    """The command lines of the simulator and the autopilot of the stack; the autopilot is given the rate and
    the kinematics the simulator runs with (``sim_cfg``, the scenario's table as the simulator reads it)."""
    py = sys.executable
    mode = "lockstep" if getattr(a, "lockstep", False) else "realtime"
    sim_cmd = [py, "-m", "simulator", "--scenario", a.scenario, "--mode", mode, "--duration",
               repr(a.duration), "--instance", str(a.instance), "--log-dir", str(out), "--progress"]
    if mode == "lockstep":  # paced: a ground station sees the vehicle at --speed times real time
        sim_cmd += ["--speed", repr(1.0 if a.speed is None else a.speed)]
    ap_cmd = [py, "-m", "autopilot", "--scenario", a.scenario, "--mode", mode, "--instance",
              str(a.instance), "--log-dir", str(out), "--params-file", str(out / "params.json"),
              *sim_cfg.run_settings.as_args()]
    sim_cmd += link_args(getattr(a, "link_loss", None), getattr(a, "link_delay_ms", None))  # (both optional)
    for flag in ("log_max_mb", "log_segment_mb", "log_rate_hz", "rt_priority"):  # the same for both processes
        if getattr(a, flag, None) is not None:
            opt = ["--" + flag.replace("_", "-"), repr(getattr(a, flag))]
            sim_cmd += opt
            ap_cmd += opt
    if a.controller:
        ap_cmd += ["--controller", a.controller]
    if a.gcs_link:
        ap_cmd += ["--gcs-link", a.gcs_link]
    if a.zenoh:
        ap_cmd += ["--zenoh", a.zenoh]
    if getattr(a, "router", None):  # the router's client, listening nowhere (docs/security.md)
        ap_cmd += ["--zenoh-connect", a.router]
    if a.zenoh != "off":  # a listener that cannot open ends the autopilot, and so the run, with the reason
        ap_cmd.append("--zenoh-required")
    if getattr(a, "secure", False):
        ap_cmd += ["--zenoh-secrets", str(secrets_dir(a, out))]
    if getattr(a, "insecure", False):
        ap_cmd.append("--insecure")
    if getattr(a, "mavlink_unsigned", False):  # (a secure stack otherwise signs its MAVLink GCS link)
        ap_cmd.append("--mavlink-unsigned")
    sim_cmd += sim_zenoh_args(a, out)
    return sim_cmd, ap_cmd


def sim_zenoh_args(a: argparse.Namespace, out: Path) -> list[str]:
    """The simulator's zenoh (the ground station's faults, ``vtav gcs fault``): a client of the autopilot's
    listener, with the simulator's credential under --secure; none with --zenoh off."""
    if a.zenoh == "off":
        return []
    endpoint = "auto" if a.zenoh is None else a.zenoh.split(",")[0].replace("0.0.0.0", "127.0.0.1")
    args = ["--zenoh", endpoint]
    if getattr(a, "secure", False):
        args += ["--zenoh-secrets", str(secrets_dir(a, out))]
    return args


def secrets_dir(a: argparse.Namespace, out: Path) -> Path:
    """Where a secure stack's secrets are: ``--secrets DIR``, else ``secrets`` in the log directory."""
    return Path(a.secrets) if getattr(a, "secrets", None) else out / "secrets"


def zenoh_refusal(a: argparse.Namespace) -> str | None:
    """Why the zenoh options cannot be used as given (an open interface not said to be, a secure one that
    contradicts itself), or None."""
    from plumbing import zenoh_session as zs

    if a.router:
        if not a.secure or a.zenoh:
            return ("--router is for a secure stack whose vehicle listens nowhere: give it with --secure, "
                    "without --zenoh")
        if not a.router.startswith("tls/") or "," in a.router:
            return f"--router takes one tls/HOST:PORT endpoint (vtav router --listen), got {a.router!r}"
    if a.zenoh == "off":
        return "--secure contradicts --zenoh off; give one of them" if a.secure else None
    if a.secure and a.insecure:
        return "--secure contradicts --insecure; give one of them"
    if getattr(a, "mavlink_unsigned", False) and not a.secure:
        return ("--mavlink-unsigned is for a secure stack, whose MAVLink GCS link is otherwise signed: add --secure "
                "(without it the link is unsigned anyway)")
    if not a.secure and (a.secrets or a.secrets_host):
        return "--secrets and --secrets-host are for a secure stack: add --secure"
    try:
        endpoints = zs.endpoints_of(a.zenoh) if a.zenoh else []
        wide = zs.not_loopback(endpoints)
    except zs.EndpointError as e:
        return str(e)
    if a.secure:
        plain = [e for e in endpoints if not e.startswith("tls/")]
        if plain:
            return (f"--secure listens on TLS only: {', '.join(plain)} is not a tls/ endpoint (e.g. "
                    f"--zenoh tls/127.0.0.1:7447)")
        return None
    if wide and not a.insecure:
        return (f"zenoh endpoint {', '.join(wide)} is not loopback: anyone who reaches it could arm the vehicle and "
                "change its gains. Secure it with --secure (TLS, authentication and access control; "
                "docs/security.md), or give --insecure to accept an open interface")
    return None


def connect_hint(a: argparse.Namespace, inst: Instance, secrets: Path) -> str:
    """How a ground station reaches a secure stack, as commands to copy."""
    endpoint = getattr(a, "router", None) or a.zenoh or inst.zenoh_listen(tls=True)
    connect = "" if endpoint == Instance(0).zenoh_listen(tls=True) else f" --connect {endpoint}"
    return (f"    vtav gcs --secrets {secrets}{connect} watch                  (operator: everything)\n"
            f"    vtav gcs --secrets {secrets} --role observer{connect} watch  (observer: reads only)\n"
            f"    another machine: copy {secrets / 'operator'} (or observer) and give it as --secrets")


def mavlink_note(a: argparse.Namespace, out: Path) -> str:
    """What the banner says of the MAVLink GCS link: signed with the secrets' key on a secure stack (and where a
    ground station finds it), unsigned when --mavlink-unsigned asked, else plain."""
    if not getattr(a, "secure", False):
        return "(QGroundControl, MAVProxy)"
    if getattr(a, "mavlink_unsigned", False):
        return ("(UNSIGNED, --mavlink-unsigned: anyone who reaches it commands the vehicle, but for a forced disarm "
                "in flight)")
    from plumbing.zenoh_security import MAVLINK_KEY

    key = secrets_dir(a, out) / "operator" / MAVLINK_KEY
    return (f"(signed, MAVLink 2 signing: the key is {key}; MAVProxy `signing key` with its text, "
            "docs/security.md)")


def link_args(loss: float | None, delay_ms: float | None) -> list[str]:
    """The simulator's options for the faults of its link given on the command line (none when not given)."""
    out = []
    if loss is not None:
        out += ["--link-loss", repr(loss)]
    if delay_ms is not None:
        out += ["--link-delay-ms", repr(delay_ms)]
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = types.ArgumentParser(prog="vtav sitl", description=__doc__)
    ap.add_argument("--scenario", default="hover")
    ap.add_argument("--duration", type=types.duration_or_until_stopped, default=0.0,
                    help="seconds of flight, above 0; 0 (the default) runs until Ctrl-C")
    ap.add_argument("--instance", type=types.instance, default=0, help="0 to 99: its ports and system id")
    ap.add_argument("--controller", choices=ControllerKind.names(), default=None)
    ap.add_argument("--log-dir", default=None, help="default runs/sitl-<instance>")
    ap.add_argument("--gcs-link", default=None, help="MAVLink GCS link target (default udpout:127.0.0.1:14550+i)")
    ap.add_argument("--zenoh", default=None, metavar="ENDPOINT|off",
                    help="zenoh listen endpoint (default tcp/127.0.0.1:7447+i, tls/127.0.0.1:7447+i with "
                         "--secure); off runs without zenoh")
    ap.add_argument("--secure", action="store_true",
                    help="zenoh with TLS, client certificates, user/password and access control by role "
                         "(docs/security.md)")
    ap.add_argument("--secrets", default=None, metavar="DIR",
                    help="the secrets of --secure, made here when it holds none (default LOG_DIR/secrets)")
    ap.add_argument("--secrets-host", action="append", default=[], metavar="NAME",
                    help="a name or address ground stations connect to, besides 127.0.0.1 and localhost "
                         "(repeatable; the vehicle's certificate must name it)")
    ap.add_argument("--mavlink-unsigned", action="store_true",
                    help="with --secure: run the MAVLink GCS link unsigned (otherwise MAVLink 2 signing with the "
                         "key of the secrets): anyone who reaches it commands the vehicle, except a forced disarm "
                         "in flight (docs/security.md)")
    ap.add_argument("--insecure", action="store_true",
                    help="accept a zenoh endpoint that is not loopback without --secure (an open interface)")
    ap.add_argument("--router", default=None, metavar="ENDPOINT",
                    help="with --secure: listen nowhere, connect the vehicle to this zenoh router (vtav router, "
                         "tls/HOST:PORT), whose access control judges the ground stations")
    ap.add_argument("--link-loss", type=types.loss_share, default=None, metavar="P",
                    help="the simulator link loses this share of the datagrams (0 to below 1), each direction")
    ap.add_argument("--link-delay-ms", type=types.delay_ms, default=None, metavar="D",
                    help="the simulator link delays every datagram this long (0 to 10000 ms), each direction")
    ap.add_argument("--lockstep", action="store_true",
                    help="run in lockstep (each step waits for the autopilot's reply: deterministic flight, "
                         "whatever the host does), paced at --speed times real time")
    ap.add_argument("--speed", type=types.speed, default=None, metavar="F",
                    help="with --lockstep: at most F times real time (default 1; 0: as fast as it goes)")
    ap.add_argument("--rt-priority", type=types.rt_priority, default=None, metavar="P",
                    help=f"the loops' SCHED_FIFO priority, where permitted (default {scheduling.DEFAULT_PRIORITY}; "
                         "0: the normal scheduler)")
    ap.add_argument("--log-max-mb", type=types.megabytes_or_none, default=None, metavar="MB",
                    help="cap on the log directory, the oldest segments removed first (default 1024; 0: none)")
    ap.add_argument("--log-segment-mb", type=types.megabytes, default=None, metavar="MB",
                    help="seal each log's open part at this size (default 16, at most a sixteenth of the cap)")
    ap.add_argument("--log-rate-hz", type=types.rate_hz, default=None, metavar="HZ",
                    help="log the steps at most this often, every event kept (default: every step)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.speed is not None and not a.lockstep:
        ap.error(f"--speed {a.speed:g}: a pace is for --lockstep (real time runs at 1)")
    try:
        inst = Instance(a.instance)
    except ValueError as e:
        ap.error(str(e))
    try:  # the simulator's own check of its table, before anything starts: the autopilot is given its values
        sim_cfg = simconfig.load(resolve_scenario(a.scenario))
        simconfig.set_link_faults(sim_cfg, loss=a.link_loss, delay_ms=a.link_delay_ms)
    except (ValueError, FileNotFoundError) as e:  # a ConfigError names the file, the key and what is accepted
        print(f"vtav sitl: {e}", file=sys.stderr)
        return REFUSED
    # before anything starts or is written: nothing may reach the other stack, nothing may listen unsecured
    why = zenoh_refusal(a) or refusal(inst, "off" if a.router else a.zenoh)
    if why:
        print(f"vtav sitl: {why}", file=sys.stderr)
        return REFUSED
    try:
        out = types.output_dir(a.log_dir or f"runs/sitl-{a.instance}")
    except types.PathRefused as e:
        print(f"vtav sitl: {e}", file=sys.stderr)
        return REFUSED
    zenoh_line = "off" if a.zenoh == "off" else (a.zenoh or inst.zenoh_listen()) + "   (vtav gcs watch)"
    if a.secure:
        from plumbing.zenoh_security import SecretsError, ensure_secrets

        secrets = secrets_dir(a, out)
        try:
            ensure_secrets(secrets, a.secrets_host, say=lambda text: print(f"vtav sitl: {text}", flush=True))
        except SecretsError as e:
            print(f"vtav sitl: {e}", file=sys.stderr)
            return REFUSED
        where = f"the router {a.router}" if a.router else a.zenoh or inst.zenoh_listen(tls=True)
        zenoh_line = (f"{where}   (TLS, authentication, access control; secrets in "
                      f"{secrets})\n{connect_hint(a, inst, secrets)}")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sim_cmd, ap_cmd = commands(a, out, sim_cfg)
    print(f"vtav sitl: scenario {a.scenario}, instance {a.instance}; logs in {out}\n"
          f"  zenoh: {zenoh_line}\n"
          f"  MAVLink GCS: {a.gcs_link or inst.gcs_mavlink()}   {mavlink_note(a, out)}\n"
          f"  Ctrl-C stops", flush=True)
    previous_term = signal.signal(signal.SIGTERM, _interrupt)  # stopped from outside: stop both, as on Ctrl-C
    sim = subprocess.Popen(sim_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    apn = subprocess.Popen(ap_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    tty = sys.stdout.isatty()
    lock = threading.Lock()
    state = {"sim": "", "ap": ""}

    def pump(proc, name: str, logf) -> None:
        with open(logf, "w") as f:
            for line in proc.stdout:
                f.write(line)
                f.flush()
                m = STATUS.search(line)
                with lock:
                    if m:
                        ph, t, r, p, z = m.groups()
                        state["sim"] = f"{ph:6s} t={float(t):7.1f} s roll={float(r):+.3f} pitch={float(p):+.3f} " \
                                       f"rad z={float(z):6.2f} m"
                        if tty:
                            sys.stdout.write(f"\r\x1b[K{state['sim']}  {state['ap']}")
                            sys.stdout.flush()
                        else:
                            print(state["sim"], flush=True)
                    else:
                        if tty:
                            sys.stdout.write("\r\x1b[K")
                        print(line.rstrip(), flush=True)

    threads = [threading.Thread(target=pump, args=(sim, "sim", out / "simulator.log"), daemon=True),
               threading.Thread(target=pump, args=(apn, "ap", out / "autopilot.log"), daemon=True)]
    for t in threads:
        t.start()
    died = None  # what ended the run early, said after both are stopped
    code = 0
    try:
        while True:
            if sim.poll() is None and apn.poll() == 0:  # it saw the simulator finish; the simulator is closing
                try:
                    sim.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    died = f"the simulator did not finish after the autopilot ended; see {out / 'simulator.log'}"
                    code = 1
                    break
            if sim.poll() is not None:  # 0: it ran its --duration (or was stopped as asked)
                if sim.returncode != 0:
                    died = f"the simulator {describe_exit(sim.returncode)}; see {out / 'simulator.log'}"
                    code = exit_status(sim.returncode)
                break
            if apn.poll() is not None:
                died = f"the autopilot {describe_exit(apn.returncode)}; see {out / 'autopilot.log'}"
                code = exit_status(apn.returncode)
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        print("\nvtav sitl: stopping")
    finally:
        stop_all((sim, apn))
        for t in threads:
            t.join(timeout=2)
        signal.signal(signal.SIGTERM, previous_term)
    if died:
        print(f"\nvtav sitl: {died}; the other process was stopped; logs in {out}", flush=True)
        return code
    print(f"\nvtav sitl: done; logs in {out}")
    return 0


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
