"""The simulator process: owns the physics, speaks MAVLink over UDP, paces lockstep or real time."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from protocols import channels as ch
from protocols import hil
from protocols.addresses import AUTOPILOT_COMPONENT_ID, SIM_PORT_BASE, SIMULATOR_COMPONENT_ID, Instance
from protocols.columnlog import ColumnLog
from protocols.frames import euler_paper_to_ned, euler_to_quat, quat_paper_to_ned, vec_paper_to_ned
from protocols.kinds import ControllerKind, ExitCode, ExitReason, Kinematics, SimOutcome
from protocols.mavlink_link import MavlinkLink, PortInUse, TlogWriter, load_signing_key
from simulator import config as simconfig
from simulator.config import LOG_COLUMNS
from simulator.integrate import advance
from simulator.sensors import SensorSuite, truth_euler_paper
from simulator.vehicle import EULER, POS, QUAT, RATES, ROTOR, VEL, initial_state

# real time: behind the wall clock by more than this, the simulator was held up by the host and slips its clock
REALTIME_MAX_LAG_S = 0.02


def _pack_msg(link, msg) -> bytes:
    return link.pack(msg)


class StopRun(Exception):
    """The run ended early; ``reason`` says why."""

    def __init__(self, reason: str, code: ExitCode) -> None:
        super().__init__(reason)
        self.reason, self.code = reason, code


class Simulator:
    """One vehicle: state, sensors, the link to its autopilot, and the step bookkeeping of both clocks."""

    def __init__(self, cfg: simconfig.SimConfig, *, controller: str, duration_s: float | None, seed: int,
                 listen: str, system_id: int, log_dir: Path | None, quiet: bool = False,
                 progress: bool = False, signing_key: bytes | None = None) -> None:
        self.cfg = cfg
        self.duration_s = cfg.duration_for(controller) if duration_s is None else duration_s
        self.vp = cfg.vehicle
        self.p = self.vp.as_array()
        self.dt = 1.0 / cfg.sensor_rate_hz
        self.dt_us = int(round(1e6 / cfg.sensor_rate_hz))
        self.sensors = SensorSuite(cfg.sensors, cfg.sensor_rate_hz, seed)
        self.gps_div = int(round(cfg.sensor_rate_hz / cfg.sensors.gps_rate_hz))
        self.system_id = system_id
        self.quiet, self.progress = quiet, progress
        tlog = TlogWriter(str(log_dir / "simulator.tlog")) if log_dir else None
        self.link = MavlinkLink(listen, system_id, SIMULATOR_COMPONENT_ID, accept_system=system_id, tlog=tlog,
                                signing_key=signing_key)
        self.link.on_peer_change = self._on_peer_change
        # flushed often: the scenario runner reads the run's progress from it
        self.log = ColumnLog(log_dir / "simulator", LOG_COLUMNS, flush_s=0.25) if log_dir else None
        self.clamp = hil.ClampCounter()
        self.counters = {"resends": 0, "late_replies": 0, "nonfinite_controls": 0, "stale_events": 0,
                         "steps": 0, "new_sessions": 0, "realtime_slips": 0, "slipped_s": 0.0}
        self._cmd_usec = -1  # real time: the step the command in force answers
        self._paper = self.vp.kinematics == Kinematics.PAPER
        self._disturbed = False
        self._reset_vehicle(full=True)
        self.u = np.zeros(8)
        self.u[0:3] = cfg.initial.rotor_rad_s
        self._warm_up()
        self.phase = ch.PHASE_WAITING
        self.k = 0  # sensor steps sent
        self.flight_k = 0  # steps integrated since release
        self.hold_k = 0
        self._phase_announce = True
        self._last_hb = 0.0
        self._stop = False
        self._new_session = False

    # --- vehicle -----------------------------------------------------------------------------------
    def _reset_vehicle(self, full: bool) -> None:
        i = self.cfg.initial
        pos = (0.0, 0.0, self.cfg.start_altitude_m) if full else tuple(self.x[POS:POS + 3])
        self.x = initial_state(self.vp, i.roll_rad, i.pitch_rad, i.yaw_rad, position_m=pos,
                               velocity_m_s=i.velocity_m_s if full else (0, 0, 0),
                               rates_rad_s=i.rates_rad_s if full else (0, 0, 0), rotor_rad_s=i.rotor_rad_s)

    def _warm_up(self) -> None:
        """Load the compiled kernels now, not on the first step (real time would see a 0.5 s gap)."""
        advance(0.0, self.x.copy(), self.u.copy(), self.p, self.dt, self.cfg.substeps)
        SensorSuite(self.cfg.sensors, self.cfg.sensor_rate_hz, 0).imu(self.x, self.u, self.p, False)

    def _on_peer_change(self, addr) -> None:
        self.counters["new_sessions"] += 1
        if self.k > 0:
            self.say(f"new autopilot session from {addr[0]}:{addr[1]}")
            if self.cfg.hold_on_new_session:
                self._new_session = True

    def say(self, text: str) -> None:
        if not self.quiet:
            print(f"[sim] {text}", flush=True)

    def run_time_s(self) -> float:
        return self.flight_k * self.dt

    # --- messages ------------------------------------------------------------------------------------
    def _frames(self) -> list[bytes]:
        """The frames of sensor step k: [HEARTBEAT], HIL_SENSOR, [HIL_GPS], [HIL_STATE_QUATERNION, HIL_STATE].
        What each frame was built from stays in ``self.last_build`` so that a signed link can sign a resend
        afresh (the same bytes again would be refused as a replay)."""
        x, p, k = self.x, self.p, self.k
        link = self.link
        t_us = k * self.dt_us
        held = self.phase == ch.PHASE_HOLD
        build = []
        now = time.monotonic()
        if self._phase_announce or now - self._last_hb >= 1.0:
            build.append((_pack_msg, (hil.heartbeat(0, 8, 0, self.phase, 4),)))  # MAV_TYPE_GENERIC
            self._phase_announce = False
            self._last_hb = now
        s = self.sensors.imu(x, self.u, p, held).tolist()
        acc = vec_paper_to_ned(s[0], s[1], s[2])  # body FLU -> FRD
        gyro = vec_paper_to_ned(s[3], s[4], s[5])
        mag = vec_paper_to_ned(s[6], s[7], s[8])
        build.append((hil.hil_sensor_frame, (t_us, acc, gyro, mag, s[9], s[10], s[11], ch.SENSOR_ALL)))
        if k % self.gps_div == 0:
            lat, lon, alt, vel = self.sensors.gps(x)
            build.append((_pack_msg, (hil.hil_gps(t_us, lat, lon, alt, vel, self.clamp),)))
        if self.cfg.truth:
            xl = x.tolist()
            lat, lon, alt = self.sensors.geodetic(xl)
            vel_ned = vec_paper_to_ned(*xl[VEL:VEL + 3])
            rates = (0.0, 0.0, 0.0) if held else vec_paper_to_ned(*xl[RATES:RATES + 3])
            if self._paper:
                q = quat_paper_to_ned(*euler_to_quat(*xl[EULER:EULER + 3]))
            else:
                q = quat_paper_to_ned(*xl[QUAT:QUAT + 4])
            build.append((hil.hil_state_quaternion_frame,
                          (t_us, q, rates, lat, lon, alt, vel_ned, acc, self.clamp)))
            if self._paper:
                eul = euler_paper_to_ned(*xl[EULER:EULER + 3])
                build.append((hil.hil_state_frame, (t_us, eul, rates, lat, lon, alt, vel_ned, acc, self.clamp)))
        self.last_build = build
        return [fn(link, *args) for fn, args in build]

    def _accept_controls(self, m) -> bool:
        """Take a HIL_ACTUATOR_CONTROLS; non-finite ones are dropped, counted, and the last command kept."""
        c = m.controls
        if not hil.controls_finite(c[0:5]):
            self.counters["nonfinite_controls"] += 1
            return False
        u = self.u
        u[0] = ch.fan_command(c[ch.FAN_CHANNELS[0]])
        u[1] = ch.fan_command(c[ch.FAN_CHANNELS[1]])
        u[2] = ch.fan_command(c[ch.FAN_CHANNELS[2]])
        u[3] = c[ch.TILT_CHANNELS[0]] * ch.TILT_SCALE_RAD
        u[4] = c[ch.TILT_CHANNELS[1]] * ch.TILT_SCALE_RAD
        return True

    # --- stepping ------------------------------------------------------------------------------------
    def _integrate(self) -> None:
        """Advance one sensor step (in flight), then apply ground and bounds."""
        if self.phase != ch.PHASE_FLIGHT:
            return
        if not self._disturbed and self.run_time_s() >= self.cfg.disturbance_start_s:
            self.u[5:8] = self.cfg.disturbance_rad_s
            self._disturbed = True
        x = advance(self.k * self.dt, self.x, self.u, self.p, self.dt, self.cfg.substeps)
        if self.cfg.ground and x[POS + 2] < 0.0:
            # resting on the ground: no sinking, no sliding, and (on its legs) no turning
            x[POS + 2] = 0.0
            if x[VEL + 2] < 0.0:
                x[VEL:VEL + 3] = 0.0
            x[RATES:RATES + 3] = 0.0
        self.x = x
        self.flight_k += 1
        if not math.isfinite(x.sum()):  # NaN and inf propagate through the sum
            bad = [LOG_COLUMNS[2 + i] for i in range(len(x)) if not math.isfinite(x[i])]
            raise StopRun(f"state not finite ({', '.join(bad[:4])})", ExitCode.DIVERGED)
        if self._paper:
            big = max(abs(x[EULER]), abs(x[EULER + 1]), abs(x[EULER + 2]))
            if big > self.cfg.max_angle_rad:
                raise StopRun(f"angle beyond {self.cfg.max_angle_rad:g} rad ({big:.4g})", ExitCode.DIVERGED)

    def _snapshot(self) -> tuple | None:
        """What the log row of this step needs: (t_s, phase, x_k, u_k); written after the next send."""
        if self.log is None:
            return None
        if self.phase == ch.PHASE_HOLD:
            t_s = -(self._hold_steps_total() - self.hold_k) * self.dt
        else:
            t_s = self.run_time_s()
        return (t_s, self.phase, self.x, self.u.copy())

    def _log(self, snap: tuple | None = None) -> None:
        """One row: the state x_k at t_k and the command u_k applied over [t_k, t_k+1]."""
        if self.log is None:
            return
        if snap is None:
            snap = self._snapshot()
        t_s, phase, x, u = snap
        r = self.log.row
        r[0] = t_s
        r[1] = phase
        r[2:15] = x[0:13]
        roll, pitch, yaw = truth_euler_paper(x, self.p)
        r[15], r[16], r[17] = roll, pitch, yaw
        if self.vp.lag_rad_s > 0:
            r[18:21] = x[ROTOR:ROTOR + 3]
        else:
            r[18:21] = u[0:3] + u[5:8]
        r[21:24] = u[0:3]
        r[24:26] = u[3:5]
        om = self.vp.omega_max_rad_s
        r[26] = 1.0 if (r[18] <= 0 or r[18] >= om or r[19] <= 0 or r[19] >= om or r[20] <= 0 or r[20] >= om) else 0.0
        if self.vp.kinematics == "paper":
            r[27] = math.acos(max(-1.0, min(1.0, math.cos(pitch) * math.cos(roll))))
        else:
            qx, qy = x[QUAT + 1], x[QUAT + 2]
            r[27] = math.acos(max(-1.0, min(1.0, 1 - 2 * (qx * qx + qy * qy))))
        self.log.write()

    def _hold_steps_total(self) -> int:
        return int(round(self.cfg.hold_s * self.cfg.sensor_rate_hz))

    def _advance_phase(self) -> bool:
        """Phase bookkeeping after a step; returns False when the run is over."""
        if self._new_session:
            self._new_session = False
            self._reset_vehicle(full=False)
            self.phase = ch.PHASE_HOLD if self._hold_steps_total() > 0 else ch.PHASE_FLIGHT
            self.hold_k = 0
            self._phase_announce = True
            self.say("back in the hold phase for the new session")
            return True
        if self.phase == ch.PHASE_HOLD:
            self.hold_k += 1
            if self.hold_k >= self._hold_steps_total():
                self.phase = ch.PHASE_FLIGHT
                self._phase_announce = True
                self.say(f"released at step {self.k + 1}")
        elif self.phase == ch.PHASE_FLIGHT and self.duration_s > 0 and self.flight_k >= round(
                self.duration_s * self.cfg.sensor_rate_hz):
            return False
        return True

    def _wait_for_autopilot(self, timeout_s: float) -> None:
        self.say(f"waiting for an autopilot (system {self.system_id}) on {self.link.url} ...")
        t0 = time.monotonic()
        last_say = t0
        while not self._stop:
            msgs = self.link.recv(0.2)
            for m in msgs or ():
                if m.get_srcComponent() == AUTOPILOT_COMPONENT_ID:
                    self.say(f"autopilot connected from {self.link.peer[0]}:{self.link.peer[1]}")
                    return
            now = time.monotonic()
            if now - last_say > 5.0:
                self.say(f"still waiting for an autopilot on {self.link.url} ({now - t0:.0f} s)")
                last_say = now
            if timeout_s > 0 and now - t0 > timeout_s:
                raise StopRun(f"no autopilot appeared within {timeout_s:g} s", ExitCode.NO_AUTOPILOT)
        raise StopRun("stopped while waiting for an autopilot", ExitCode.OK)

    def _start(self) -> None:
        self.k = 1
        self.phase = ch.PHASE_HOLD if self._hold_steps_total() > 0 else ch.PHASE_FLIGHT
        self._phase_announce = True

    def run_lockstep(self, wait_s: float = 0.0, give_up_s: float = 10.0) -> None:
        self._wait_for_autopilot(wait_s)
        self._start()
        resend_after = self.cfg.lockstep_timeout_s
        t_print = time.monotonic()
        link = self.link
        pending = None
        while not self._stop:
            frames = self._frames()
            datagram = b"".join(frames)
            t_us = self.k * self.dt_us
            link.send_bytes(datagram)
            # off the critical path: the autopilot is computing now
            if link.tlog is not None:
                for f in frames:
                    link.tlog.write(f)
            if pending is not None:
                self._log(pending)
                pending = None
            waited = 0.0
            got = False
            while not got:
                msgs = link.recv(resend_after)
                if msgs is None:
                    waited += resend_after
                    if self._stop:
                        return
                    if waited >= give_up_s:
                        raise StopRun(f"the autopilot stopped answering (no reply for {give_up_s:g} s)",
                                      ExitCode.AUTOPILOT_LOST)
                    self.counters["resends"] += 1
                    if self.counters["resends"] <= 5 or self.counters["resends"] % 100 == 0:
                        self.say(f"no reply to step {self.k} after {waited:.2f} s, resending "
                                 f"(resends so far: {self.counters['resends']})")
                    if self._new_session:  # a restarted autopilot: re-announce the phase
                        break
                    if link.signing:  # the same bytes again would be refused as a replay
                        datagram = b"".join(fn(link, *args) for fn, args in self.last_build)
                    link.send_bytes(datagram)
                    continue
                for m in msgs:
                    if m._type == "HIL_ACTUATOR_CONTROLS":
                        if m.time_usec == t_us:
                            if not got:
                                self._accept_controls(m)
                                got = True
                            else:
                                self.counters["late_replies"] += 1
                        else:
                            self.counters["late_replies"] += 1
            if not got and self._new_session:
                self._advance_phase()
                continue
            pending = self._snapshot()
            self._integrate()
            self.counters["steps"] += 1
            if not self._advance_phase():
                break
            self.k += 1
            if self.progress and (self.k & 1023) == 0:
                now = time.monotonic()
                if now - t_print > 1.0:
                    t_print = now
                    self._print_progress()
        if pending is not None:
            self._log(pending)
        self._finish()

    def run_realtime(self, wait_s: float = 0.0) -> None:
        """Sensor messages paced to the wall clock with absolute deadlines; the newest valid command held.

        Every reply waiting is read before each step, also when the simulator is behind its deadlines. When
        the simulator itself was held up (by the host) for more than ``REALTIME_MAX_LAG_S``, it does not
        catch up in a burst of steps that no autopilot could answer: it slips its clock by the lag (counted
        as ``realtime_slips`` and ``slipped_s``), as a simulator with a real-time factor below one does. The
        stale-command timeout is measured in simulated time, so a simulator that was held up does not take
        its own pause for a silent autopilot."""
        self._wait_for_autopilot(wait_s)
        self._start()
        link = self.link
        link.send_bytes(b"".join(self._frames()))
        t0 = time.monotonic()
        last_cmd_k = self.k
        stale_steps = self.cfg.stale_timeout_s / self.dt
        stale = False
        t_print = t0
        while not self._stop:
            deadline = t0 + self.k * self.dt
            lag = time.monotonic() - deadline
            if lag > REALTIME_MAX_LAG_S:
                t0 += lag
                deadline += lag
                self.counters["realtime_slips"] += 1
                self.counters["slipped_s"] += lag
                n = self.counters["realtime_slips"]
                if n <= 5 or n % 100 == 0:
                    self.say(f"held up for {lag:.3f} s by the host: the simulated clock slips (slips so far: {n})")
            while True:
                left = deadline - time.monotonic()
                msgs = link.recv(left, spin=0.0) if left > 0 else link.recv_nowait()
                if msgs is None:
                    if left <= 0:
                        break
                    continue
                for m in msgs:
                    if m._type == "HIL_ACTUATOR_CONTROLS" and self._accept_newer(m):
                        last_cmd_k = self.k
                        if stale:
                            stale = False
                            self.say("commands are back")
            if self.k - last_cmd_k > stale_steps and self.phase == ch.PHASE_FLIGHT:
                if not stale:
                    stale = True
                    self.counters["stale_events"] += 1
                    self.say(f"no command for {(self.k - last_cmd_k) * self.dt:.2f} s: "
                             f"stale action '{self.cfg.stale_action}'")
                if self.cfg.stale_action == "zero":
                    self.u[0:3] = 0.0
            self._log()
            self._integrate()
            self.counters["steps"] += 1
            if not self._advance_phase():
                break
            self.k += 1
            link.send_bytes(b"".join(self._frames()))
            now = time.monotonic()
            if self.progress and now - t_print > 1.0:
                t_print = now
                self._print_progress()
        self._finish()

    def _accept_newer(self, m) -> bool:
        """Real time: take a reply only if it answers a newer step than the command in force (a late reply
        to an older step, delivered after a newer one, is counted and dropped)."""
        if m.time_usec <= self._cmd_usec:
            self.counters["late_replies"] += 1
            return False
        if not self._accept_controls(m):
            return False
        self._cmd_usec = m.time_usec
        return True

    def _print_progress(self) -> None:
        roll, pitch, _ = truth_euler_paper(self.x, self.p)
        ph = ch.PHASE_NAMES[self.phase]
        print(f"[sim] {ph} t={self.run_time_s():7.2f}/{self.duration_s:g} s roll={roll:+.4f} "
              f"pitch={pitch:+.4f} z={self.x[2]:.1f} m", flush=True)

    def _finish(self) -> None:
        self._log()  # the final state, at t = duration
        self.phase = ch.PHASE_FINISHED
        for _ in range(3):
            self.link.send_bytes(self.link.pack(hil.heartbeat(0, 8, 0, ch.PHASE_FINISHED, 4)))

    def result(self, outcome: str, reason: str) -> dict:
        return {"outcome": outcome, "reason": reason, "sim_time_s": self.run_time_s(), "steps": self.k,
                "clamped_fields": self.clamp.fields, "clamped_messages": self.clamp.messages,
                **self.counters, "link": self.link.stats.as_dict()}

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
        self.link.close()


def port_in_use_hint(port: int) -> str:
    """What to say when the simulator's UDP port is taken: the port, whose it probably is, what to do."""
    index = port - SIM_PORT_BASE
    if 0 <= index <= 99:
        return (f"UDP port {port} is in use (another stack on instance {index}?); choose a free instance "
                f"with --instance N, or another port with --listen udpin:HOST:PORT")
    return f"UDP port {port} is in use (another simulator?); choose a free port with --listen udpin:HOST:PORT"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vtav sim", description="The vehicle's physics process (MAVLink over UDP).")
    ap.add_argument("--scenario", default="hover", help="scenario name or TOML file (its [simulator] table)")
    ap.add_argument("--controller", choices=ControllerKind.names(), default=ControllerKind.SAC.value,
                    help="which of the scenario's durations to run")
    ap.add_argument("--duration", type=float, default=None, help="seconds of flight after release (0: forever)")
    ap.add_argument("--seed", type=int, default=1, help="sensor noise seed")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--instance", type=int, default=0, help="instance index (ports and system id offset)")
    ap.add_argument("--listen", default=None, help="connection string (default udpin:127.0.0.1:4560+instance)")
    ap.add_argument("--rate", type=float, default=None,
                    help="sensor rate in Hz (the control rate); the physics rate follows when it equalled it")
    ap.add_argument("--kinematics", choices=Kinematics.names(), default=None,
                    help="override the scenario's attitude kinematics")
    ap.add_argument("--print-run-settings", action="store_true",
                    help="print the autopilot's options for this run (--rate R --kinematics K) and exit")
    ap.add_argument("--no-truth", action="store_true", help="send no ground truth, only sensors")
    ap.add_argument("--hold-on-new-session", action="store_true",
                    help="go back into the hold phase when a new autopilot session appears")
    ap.add_argument("--log-dir", default=None, help="write simulator.csv, simulator.tlog, simulator.json here")
    ap.add_argument("--wait", type=float, default=0.0, help="give up after this long without an autopilot")
    ap.add_argument("--give-up", type=float, default=10.0, help="lockstep: stop after this long without a reply")
    ap.add_argument("--signing-key", default=None,
                    help="file with the MAVLink 2 signing key (32 bytes, 64 hex digits or a passphrase)")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from protocols.scenarios import resolve_scenario

    try:
        path = resolve_scenario(args.scenario)
        cfg = simconfig.load(path)
        if args.rate is not None:
            simconfig.set_sensor_rate(cfg, args.rate)
        if args.kinematics is not None:
            cfg.kinematics = cfg.vehicle.kinematics = Kinematics(args.kinematics)
    except (ValueError, FileNotFoundError) as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    if args.print_run_settings:  # what an autopilot started on its own must be given (docker/entrypoint.sh)
        print(" ".join(cfg.run_settings.as_args()))
        return ExitCode.OK
    if args.no_truth:
        cfg.truth = False
    if args.hold_on_new_session:
        cfg.hold_on_new_session = True
    inst = Instance(args.instance)
    try:
        key = load_signing_key(args.signing_key) if args.signing_key else None
    except (OSError, ValueError) as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    log_dir = Path(args.log_dir) if args.log_dir else None
    if log_dir:
        log_dir.mkdir(parents=True, exist_ok=True)
    listen = args.listen or inst.sim_listen()
    try:
        sim = Simulator(cfg, controller=args.controller, duration_s=args.duration, seed=args.seed,
                        listen=listen, system_id=inst.system_id, log_dir=log_dir,
                        quiet=args.quiet, progress=args.progress, signing_key=key)
    except PortInUse as e:  # the port is another simulator's: sharing it would steal that one's autopilot
        print(f"vtav sim: {port_in_use_hint(e.port)}", file=sys.stderr)
        return ExitCode.REFUSED
    except OSError as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED

    def _stop(signum, frame):
        sim._stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    outcome, reason, code = SimOutcome.COMPLETED, f"ran {sim.duration_s:g} s", ExitCode.OK
    try:
        if args.mode == "lockstep":
            sim.run_lockstep(args.wait, args.give_up)
        else:
            sim.run_realtime(args.wait)
        if sim._stop:
            outcome, reason = SimOutcome.STOPPED, ExitReason.STOPPED_BY_SIGNAL
    except StopRun as e:
        outcome = SimOutcome.STOPPED if e.code == ExitCode.OK else SimOutcome.ABORTED
        reason, code = e.reason, e.code
        sim.say(f"run ended: {e.reason}")
    finally:
        res = sim.result(outcome, reason)
        sim.close()
        if log_dir:
            (log_dir / "simulator.json").write_text(json.dumps(res, indent=2))
    sim.say(f"{outcome}: {reason}; steps {res['steps']}, resends {res['resends']}, "
            f"dropped {res['link']['dropped']}, clamped fields {res['clamped_fields']}"
            + (f", clock slips {res['realtime_slips']} ({res['slipped_s']:.2f} s)" if res["realtime_slips"] else ""))
    return code
