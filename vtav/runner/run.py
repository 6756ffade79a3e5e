"""Runs one scenario: validates the file, starts the simulator and the autopilot as two OS processes over
real UDP in lockstep, shows progress, stops both cleanly, and writes metrics, logs and the figure.

The simulator binds a free port itself (port 0) and reports it in a file, so runs side by side never race for
a port; each process is in its own process group, killed with the run (also when the process running it dies),
and a run can have a wall-clock timeout."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from autopilot import config as apconfig
from plumbing import arguments
from plumbing.scenarios import resolve_scenario
from protocols.columnlog import RowCounter, log_dir, read_log
from protocols.kinds import ControllerKind, EstimatorMode, ExitCode, Kinematics
from simulator import config as simconfig
from simulator.config import LOG_COLUMNS
from vtav.runner import metrics as metrics_mod
from vtav.runner.processes import describe_exit, start_in_group, stop_all


class RunError(RuntimeError):
    """A run that could not be completed; the message says which process and why."""


@dataclass
class RunSpec:
    scenario: str
    controller: str | None = None
    estimator: str | None = None
    rate_hz: float | None = None
    duration_s: float | None = None
    seed: int = 1
    out: Path | None = None
    progress: bool = True
    kinematics: str | None = None  # override the scenario's: a Kinematics ("quaternion" or "paper")
    pause_autopilot_s: float = 0.0  # stop the autopilot process (SIGSTOP) this long, mid-run (tests)
    extra_ap_args: tuple = ()
    extra_sim_args: tuple = ()
    link_loss: float | None = None  # over the scenario's [simulator.link] loss (--link-loss)
    link_delay_ms: float | None = None  # over its delay_ms (--link-delay-ms)
    timeout_s: float | None = None  # wall-clock limit of the whole run (None: none); a RunError when exceeded
    figure: bool = True  # draw the run's figure (a sweep does not)


PORT_FILE = "simulator.port"  # where the simulator of a run writes the port it bound (port 0: a free one)
PORT_WAIT_S = 30.0  # how long the simulator may take to bind and report its port


def free_udp_port() -> int:
    """A UDP port free now (it may be taken before it is used: the tests' scripted peers only)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def load_scenario(name: str):
    """Validate both sections and the expectations up front so a bad file fails before any process starts."""
    path = resolve_scenario(name)
    sim_cfg = simconfig.load(path)
    ap_cfg = apconfig.load(path)
    meta = tomllib.loads(path.read_text())
    expectations(path, meta, sim_cfg, ap_cfg)
    return path, sim_cfg, ap_cfg, meta


def expectations(path: Path, meta: dict, sim_cfg: simconfig.SimConfig, ap_cfg: apconfig.AutopilotConfig):
    """The scenario's ``[expect]`` (vtav.testing.expect), checked; None when it has none."""
    from vtav.testing import expect

    return expect.parse(meta.get(expect.TABLE), str(path), controller=ap_cfg.controller.value,
                        estimator=ap_cfg.estimator.value,
                        durations={c: sim_cfg.duration_for(ControllerKind(c)) for c in ControllerKind.names()})


def _tail(path: Path, n: int = 8) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except FileNotFoundError:
        return "(no output)"
    return "\n".join("    " + ln for ln in lines[-n:])


def commands(spec: RunSpec, path: Path, sim_cfg: simconfig.SimConfig, controller: ControllerKind,
             estimator: EstimatorMode, duration: float, out: Path, port: int) -> tuple[list[str], list[str]]:
    """The command lines of the simulator and the autopilot of a run. ``sim_cfg`` is updated to the rate and
    the kinematics the simulator will run with (the scenario's, or the run's overrides); the autopilot is
    given the same, always."""
    py = sys.executable
    rate = sim_cfg.sensor_rate_hz if spec.rate_hz is None else spec.rate_hz  # (0 is refused, not the default)
    sim_cmd = [py, "-m", "simulator", "--scenario", str(path), "--controller", controller.value,
               "--duration", repr(duration), "--seed", str(spec.seed), "--mode", "lockstep",
               "--listen", f"udpin:127.0.0.1:{port}", "--log-dir", str(out), "--wait", "30", "--give-up", "10"]
    if port == 0:  # a free port, taken by the simulator itself and reported in a file
        sim_cmd += ["--port-file", str(out / PORT_FILE)]
    if rate != sim_cfg.sensor_rate_hz:  # each sensor sample is one control step: both follow --rate
        simconfig.set_sensor_rate(sim_cfg, rate)
        sim_cmd += ["--rate", repr(rate)]
    if spec.kinematics:
        sim_cfg.kinematics = Kinematics(spec.kinematics)
        sim_cmd += ["--kinematics", sim_cfg.kinematics.value]
    if estimator != EstimatorMode.TRUTH:
        sim_cmd.append("--no-truth")  # nothing but sensors reaches the autopilot
    if spec.link_loss is not None:
        sim_cmd += ["--link-loss", repr(spec.link_loss)]
    if spec.link_delay_ms is not None:
        sim_cmd += ["--link-delay-ms", repr(spec.link_delay_ms)]
    sim_cmd += list(spec.extra_sim_args)
    ap_cmd = [py, "-m", "autopilot", "--scenario", str(path), "--controller", controller.value,
              "--estimator", estimator.value, "--mode", "lockstep", *sim_cfg.run_settings.as_args(),
              "--connect", f"udpout:127.0.0.1:{port}", "--log-dir", str(out), "--zenoh", "off",
              "--gcs-link", "off"] + list(spec.extra_ap_args)
    return sim_cmd, ap_cmd


def _read_ahead() -> None:
    """What reading the logs back needs (pandas, pyarrow's Parquet: a second or more, cold), imported on a
    thread of its own while the processes start and step, instead of after them (the fixed cost's stop)."""
    if "pandas" in sys.modules and "pyarrow.parquet" in sys.modules:
        return

    def load() -> None:
        import pandas  # noqa: F401
        import pyarrow.parquet  # noqa: F401

    threading.Thread(target=load, name="read-ahead", daemon=True).start()


def fixed_cost(asked: float, marks: dict, done: float) -> dict:
    """``{start, stepping, stop}`` wall seconds of a run (``metrics.NESTED["fixed_cost_s"]``) from the time it
    was asked for, the simulator's marks (its first sensor datagram and its loop's end on the same clock) and
    the time its metrics were ready; each None where the simulator marked nothing (it never stepped)."""
    first, end = marks.get("first_step"), marks.get("loop_end")
    if first is None or end is None:
        return {"start": None, "stepping": None, "stop": None}
    return {"start": round(first - asked, 3), "stepping": round(end - first, 3), "stop": round(done - end, 3)}


def wait_for_port(sim: subprocess.Popen, path: Path, timeout_s: float = PORT_WAIT_S) -> int | None:
    """The port the simulator reports having bound, once the file is there; None if it ended or took too long."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and sim.poll() is None:
        try:
            return int(path.read_text())
        except (FileNotFoundError, ValueError):
            time.sleep(0.005)
    return None


def run(spec: RunSpec) -> dict:
    asked = time.monotonic()  # the fixed cost's start (the system-wide clock the simulator marks its steps by)
    path, sim_cfg, ap_cfg, _ = load_scenario(spec.scenario)
    simconfig.set_link_faults(sim_cfg, loss=spec.link_loss, delay_ms=spec.link_delay_ms)  # refused before a start
    controller = ControllerKind(spec.controller or ap_cfg.controller)
    estimator = EstimatorMode(spec.estimator or ap_cfg.estimator)
    duration = spec.duration_s if spec.duration_s is not None else sim_cfg.duration_for(controller)
    if spec.duration_s is None and duration <= 0:
        raise RunError(f"scenario {path.stem} has no fixed duration; pass --duration")
    if not (math.isfinite(duration) and 0 < duration <= arguments.MAX_SECONDS):  # a run that would never end
        raise RunError(f"duration {duration!r} is not accepted; accepted: {arguments.duration.accepted}")
    name = path.stem
    try:
        out = arguments.output_dir(spec.out or Path("runs") / f"{name}-{controller}-{estimator}")
    except arguments.PathRefused as e:
        raise RunError(str(e)) from None
    for old in ("simulator.csv", "autopilot.csv", "simulator.bin", "autopilot.bin", "simulator.tlog",
                "autopilot.tlog", "gcs.tlog", "metrics.json", PORT_FILE):
        (out / old).unlink(missing_ok=True)
    for stem in ("simulator", "autopilot"):  # an earlier run's logs: not to be read as this one's
        shutil.rmtree(log_dir(out / stem), ignore_errors=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sim_cmd, ap_cmd = commands(spec, path, sim_cfg, controller, estimator, duration, out, 0)
    rate = sim_cfg.sensor_rate_hz
    sim_out = open(out / "simulator.log", "w")
    ap_out = open(out / "autopilot.log", "w")
    t0 = time.monotonic()
    sim = start_in_group(sim_cmd, stdout=sim_out, stderr=subprocess.STDOUT, env=env)
    _read_ahead()
    procs = [sim]
    label = f"{name} {controller}/{estimator}"
    interrupted = False
    paused = spec.pause_autopilot_s <= 0
    failure = None
    try:
        port = wait_for_port(sim, out / PORT_FILE)
        if port is None:
            raise RunError(f"{label}: the simulator " + (f"{describe_exit(sim.returncode)} before it listened"
                           if sim.returncode is not None else f"reported no port within {PORT_WAIT_S:g} s")
                           + ":\n" + _tail(out / "simulator.log"))
        ap_cmd[ap_cmd.index("--connect") + 1] = f"udpout:127.0.0.1:{port}"
        ap = start_in_group(ap_cmd, stdout=ap_out, stderr=subprocess.STDOUT, env=env)
        procs.append(ap)
        counter = RowCounter(out / "simulator", len(LOG_COLUMNS))
        hold_rows = int(round(sim_cfg.hold_s * rate))
        last_print = 0.0
        while True:
            rc_sim, rc_ap = sim.poll(), ap.poll()
            if rc_sim is not None:
                break
            if rc_ap == 0:  # it saw the simulator's FINISHED heartbeat; the simulator is closing its log
                try:
                    sim.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    failure = "the simulator did not finish after the autopilot ended"
                break
            if rc_ap is not None:
                failure = f"the autopilot {describe_exit(rc_ap)} before the simulator finished:\n" + \
                    _tail(out / "autopilot.log")
                break
            now = time.monotonic()
            if spec.timeout_s is not None and now - t0 > spec.timeout_s:
                failure = f"timed out after {spec.timeout_s:g} s (wall clock)"
                break
            rows = counter.rows()
            if rows is not None:
                t_sim = max(rows - hold_rows, 0) / rate
                if not paused and t_sim > duration / 2:
                    ap.send_signal(signal.SIGSTOP)
                    time.sleep(spec.pause_autopilot_s)
                    ap.send_signal(signal.SIGCONT)
                    paused = True
                if spec.progress and now - last_print > 0.5:
                    last_print = now
                    el = now - t0
                    sys.stderr.write(f"\r[{label}] {t_sim:6.1f}/{duration:g} s simulated, "
                                     f"{el:5.1f} s wall, {t_sim / max(el, 1e-9):4.1f}x real time ")
                    sys.stderr.flush()
            try:  # back at once when the simulator ends
                sim.wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                pass
    except KeyboardInterrupt:
        interrupted = True
    finally:
        stop_all(procs)
        sim_out.close()
        ap_out.close()
        if spec.progress:
            sys.stderr.write("\n")
    wall = time.monotonic() - t0
    if interrupted:
        raise KeyboardInterrupt
    if failure:
        raise RunError(f"{label}: {failure}")
    if sim.returncode not in (ExitCode.OK, ExitCode.DIVERGED):  # a divergence the metrics report
        raise RunError(f"{label}: the simulator {describe_exit(sim.returncode)}:\n" + _tail(out / "simulator.log"))
    if not paused:
        raise RunError(f"{label}: the run ended before the autopilot could be paused mid-run; use a longer --duration")
    sim_res = json.loads((out / "simulator.json").read_text())
    ap_res = json.loads((out / "autopilot.json").read_text()) if (out / "autopilot.json").exists() else {}
    sim_df = read_log(out / "simulator")
    ap_df = read_log(out / "autopilot")
    trim = tuple(float(ap_res.get("trim_rad_s", [0, 0, 0])[i]) for i in range(3))
    m = metrics_mod.compute(sim_df, ap_df, sim_res, ap_res, scenario=name, controller=controller,
                            estimator=estimator, rate_hz=rate, kinematics=sim_cfg.kinematics, wall_time_s=wall,
                            trim=trim)
    reason = m.pop("diverged_reason", None)
    m["fixed_cost_s"] = fixed_cost(asked, sim_res.get("monotonic_s") or {}, time.monotonic())
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    m["_warm"] = bool(getattr(sim, "warm", False))
    m["_reason"] = reason
    m["_out"] = str(out)
    if not spec.figure:
        return m
    from vtav.runner.figures import plot_runs

    plot_runs([(f"{name}: {controller.upper()} ({estimator})", sim_df, ap_df, trim)], out / f"{name}.png",
              f"vtav-sitl scenario {name}")
    return m
