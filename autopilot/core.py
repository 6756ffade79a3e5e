"""The autopilot's step: estimate -> outer loops -> attitude controller -> mixer -> outputs, plus arming,
failsafes and the one validated path for parameters and commands. No sockets, no clocks of its own."""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
from dataclasses import dataclass, field

from autopilot.binding import CONTROLLER_KINDS, BindError, Binding, bind
from autopilot.config import AutopilotConfig
from autopilot.estimator import make_estimator
from autopilot.failsafe import ACTIONS, Failsafe
from autopilot.flightlog import IDX
from autopilot.params import BY_NAME, ParamError, ParamStore, check_value
from protocols import channels as ch
from protocols.frames import euler_ned_to_paper, vec_ned_to_paper

CONTROLLERS = CONTROLLER_KINDS
#: The time step given to the laws is bounded to these multiples of the nominal period (lost datagrams,
#: a stalled sender); each bounded step is counted.
DT_BOUNDS = (0.2, 5.0)
#: Rotor commands beyond this (rad/s), or not a number, are limited (and counted) before they go on the
#: wire: a legal but silly gain may make a law diverge, never the reply (HIL_ACTUATOR_CONTROLS are float32)
CMD_LIMIT_RAD_S = 1e9


def _when(t_s: float) -> str:
    return "before release:" if t_s < 0 else f"t={t_s:.3f} s"


class CommandError(ValueError):
    """A refused command; the message says why."""


@dataclass
class Pending:
    """A command waiting for the next step boundary; ``done`` is set with ``result`` or ``error``."""

    kind: str
    args: dict
    source: str
    done: threading.Event = field(default_factory=threading.Event)
    result: object = None
    error: str | None = None

    def wait(self, timeout: float) -> object:
        if not self.done.wait(timeout):
            raise TimeoutError(f"command {self.kind} was not applied within {timeout:g} s (is the loop running?)")
        if self.error is not None:
            raise CommandError(self.error)
        return self.result


@dataclass
class Sample:
    """One HIL_SENSOR step as the core sees it (MAVLink frames: body FRD, NED)."""

    time_usec: int
    gyro: tuple
    accel: tuple
    mag: tuple
    baro_alt_m: float


class Autopilot:
    def __init__(self, cfg: AutopilotConfig, params: ParamStore, rate_hz: float, *, lockstep: bool,
                 kinematics: str = "rigid", say=print) -> None:
        self.cfg = cfg
        self.params = params
        self.rate_hz = rate_hz
        self.lockstep = lockstep
        self.delay_samples = 0 if lockstep else 1
        self.say = say
        self.kinematics = kinematics
        self.commands: queue.SimpleQueue[Pending] = queue.SimpleQueue()
        self._said = [0.0, 0, 0]  # rate limit of command messages: window start, count, suppressed
        self.command_log: list[tuple] = []
        self.commands_refused = 0
        self.notices: list[str] = []  # start-up warnings (saved parameters set aside), for the links
        self.cmd_limited = 0  # steps whose rotor commands were limited to CMD_LIMIT_RAD_S
        self.dt_bounded = 0  # steps whose time step was bounded to DT_BOUNDS x the nominal period
        self.truth = None  # (roll, pitch, yaw, p, q, r) NED/FRD, when the simulator sends it
        self.phase = ch.PHASE_WAITING
        self.armed = False
        self.arm_refusal: str | None = None
        self.failsafe = Failsafe()
        self.ref_roll = cfg.reference_roll_rad  # paper's frame
        self.ref_pitch = cfg.reference_pitch_rad
        self.ref_height_m: float | None = None
        self.release_usec: int | None = None
        self.last_sensor_usec: int | None = None
        self.sensor_count = 0
        self.gps_origin = None
        self.gps_count = 0
        self.last_v = (0.0, 0.0, 0.0)
        self.last_cmd = (0.0, 0.0, 0.0)
        self._arm_pending = False
        self.operator_disarmed = False
        self.eff_ref = (0.0, 0.0)
        self.att_paper = (0.0, 0.0, 0.0)  # the estimate used by the laws, paper's frame
        self.rates_paper = (0.0, 0.0, 0.0)  # the reference the controller used last (after velocity hold), paper frame
        self._prepared: collections.deque[Binding] = collections.deque(maxlen=8)  # bindings made ahead
        # the binding in force: raises BindError at start when the values cannot fly
        self.binding = bind(params.as_dict(), rate_hz=rate_hz, delay_samples=self.delay_samples,
                            kinematics=kinematics)
        self.controller = None
        self._start_from: tuple[float, float] | None = None
        self.bumpless_switch: bool | None = None  # whether the last switch of law was bumpless
        self.controller_kind = self.binding.controller
        self.estimator_mode = self.binding.estimator
        self.est = None
        self._adopt(self.binding)
        self.est = self._make_estimator()
        self._own_change = False
        self._foreign_change = False
        params.subscribe(self._on_param)

    # --- the parameter binding (autopilot/binding.py): start, every change, one path ---------------
    def _make_estimator(self):
        if self.estimator_mode == "imu":
            est = make_estimator("ekf", **self.binding.estimator_options)
        else:
            est = make_estimator("truth")
        est.defer_covariance = True  # the loop calls after_reply() -> est.post_step()
        return est

    def propose(self, changes: dict) -> Binding:
        """The binding the loop would use with ``changes`` (checked values) over the values in force;
        raises :class:`BindError` with the reason. Nothing changes in force; a binding made on another
        thread (``submit``) is kept for the step boundary, which then only compares the values."""
        values = dict(self.binding.values)
        values.update(changes)
        for b in tuple(self._prepared):
            if b.values == values:
                return b
        b = bind(values, rate_hz=self.rate_hz, delay_samples=self.delay_samples, kinematics=self.kinematics)
        self._prepared.append(b)
        return b

    def _adopt(self, b: Binding) -> None:
        """Put a checked binding in force: gains go to the running law (bumpless), a new law starts from
        the old one's output, the mixer, trim and bound follow. Everything that can fail is built first."""
        controller = None
        if self.controller is None or b.controller != self.controller_kind:
            controller = b.make_controller(b.controller)
            if self.controller is not None and self.armed:  # the new law starts from the old one's output,
                self._start_from = self.last_v[:2]  # on the inputs of its first step (see step())
        else:
            new, old = b.gains(b.controller), self.binding.gains(b.controller)
            changed = {k: x for k, x in new.items() if old.get(k) != x}
            if changed:
                self.controller.set_gains(**changed)  # checks both axes before either changes
        restart_est = b.estimator != self.estimator_mode or b.estimator_options != self.binding.estimator_options
        self.binding = b
        self.pc = b.values
        self.mixer = b.mixer
        self.loop_gain = b.loop_gain
        self.k_limit = b.k_limit if b.k_limit is not None else math.nan
        if controller is not None:
            self.controller = controller
            self.controller_kind = b.controller
        if restart_est and self.est is not None:
            self.estimator_mode = b.estimator
            self.est = self._make_estimator()
            self.est.set_held(self.phase == ch.PHASE_HOLD)
            self.say(f"estimator restarted ({b.estimator})")

    def _on_param(self, name: str, old, new) -> None:
        if not self._own_change:  # the store was changed by another path than the commands: bind it too
            self._foreign_change = True

    def _set(self, name: str, value) -> None:
        """Store a value that has been bound (the observers hear of it in this thread)."""
        self._own_change = True
        try:
            self.params.set(name, value)
        finally:
            self._own_change = False

    def _bind_foreign_change(self) -> None:
        """A change made on the store directly: bind it, or put the store back to the values in force."""
        self._foreign_change = False
        values = self.params.as_dict()
        try:
            b = bind(values, rate_hz=self.rate_hz, delay_samples=self.delay_samples, kinematics=self.kinematics)
            if self.armed and b.estimator_options != self.binding.estimator_options:
                raise CommandError("the estimator's parameters can change only while disarmed")
            self._adopt(b)
        except (BindError, CommandError, ValueError) as e:
            for name, v in self.binding.values.items():
                if values[name] != v:
                    self._set(name, v)
            self.say(f"a parameter change outside the command path was undone: {e}")

    # --- commands (from zenoh, the MAVLink GCS link, the CLI): one validated path -----------------
    def submit(self, kind: str, /, source: str = "local", **args) -> Pending:
        """Queue a command for the next step boundary, where it is checked in full, bound and applied
        (or refused with the reason); obviously bad input is refused here at once."""
        p = Pending(kind, args, source)
        try:
            self._validate(kind, args)
        except (CommandError, ParamError) as e:
            p.error = str(e)
            p.done.set()
            return p
        if kind in ("param_set", "controller"):
            self._warm_cache(kind, args)
        self.commands.put(p)
        return p

    def _warm_cache(self, kind: str, a: dict) -> None:
        """Compute the binding a change will need on the caller's thread, so that the stability limit (which
        takes milliseconds) is cached when the loop binds it at the step boundary."""
        try:
            if kind == "controller":
                self.propose({"CTL_TYPE": CONTROLLER_KINDS.index(a["kind"])})
            else:
                self.propose({a["name"]: check_value(BY_NAME[a["name"]], a["value"])})
        except Exception:  # the step boundary decides and says why
            pass

    def _validate(self, kind: str, a: dict) -> None:
        if kind == "param_set":
            name = a.get("name")
            if not isinstance(name, str):
                raise CommandError(f"parameter name {name!r} is not accepted; accepted: a parameter name (text)")
            if name not in BY_NAME:
                self.params.definition(name)  # raises ParamError naming close matches
            check_value(BY_NAME[name], a.get("value"))
        elif kind == "controller":
            if a.get("kind") not in CONTROLLER_KINDS:
                raise CommandError(f"controller {a.get('kind')!r} is not known; accepted: "
                                   f"{', '.join(CONTROLLER_KINDS)}")
        elif kind == "setpoint":
            for key, lim in (("roll_rad", ch.SETPOINT_MAX_TILT_RAD), ("pitch_rad", ch.SETPOINT_MAX_TILT_RAD)):
                v = a.get(key)
                if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool)
                                      or not math.isfinite(v) or abs(v) > lim):
                    raise CommandError(f"setpoint {key} = {v!r} is not accepted; accepted: a number "
                                       f"within +-{lim} rad")
            h = a.get("height_m")
            if h is not None:
                if not isinstance(h, (int, float)) or isinstance(h, bool) or not math.isfinite(h):
                    raise CommandError(f"setpoint height_m = {h!r} is not accepted; accepted: a finite number")
                if self.pc["HGT_HOLD_EN"] < 0.5:
                    raise CommandError("setpoint height_m refused: height hold is off (set HGT_HOLD_EN = 1)")
        elif kind not in ("arm", "disarm", "reset_adaptation"):
            raise CommandError(f"command {kind!r} is not known; accepted: arm, disarm, controller, "
                               f"reset_adaptation, setpoint, param_set")

    def process_commands(self, t_s: float) -> None:
        """Apply every queued command at this step boundary, and log it. Nothing a command carries can
        leave this method by an exception: a command that fails is refused with its reason."""
        if self._foreign_change:
            self._bind_foreign_change()
        if self.commands.empty():
            return
        while True:
            try:
                p = self.commands.get_nowait()
            except queue.Empty:
                break
            try:
                p.result = self._apply(p.kind, p.args)
            except (CommandError, ParamError, BindError) as e:
                p.error = str(e)
            except Exception as e:  # a defect, not the operator's fault: refused all the same, loop goes on
                p.error = f"internal error while applying {p.kind}: {type(e).__name__}: {e}"
            if p.error is not None:
                self.commands_refused += 1
            self.command_log.append((t_s, p.source, p.kind, dict(p.args), p.error or "ok"))
            self._say_command(f"t={t_s:.3f} s {p.source}: {p.kind} {p.args} -> {p.error or 'ok'}")
            p.done.set()

    def _say_command(self, text: str) -> None:
        """Every command is in the command log; at most 10 a second are also printed."""
        now = time.monotonic()
        w = self._said
        if now - w[0] > 1.0:
            if w[2]:
                self.say(f"({w[2]} more commands applied; all are in the command log)")
            w[0], w[1], w[2] = now, 0, 0
        if w[1] < 10:
            w[1] += 1
            self.say(text)
        else:
            w[2] += 1

    def _set_param(self, name: str, value) -> float | int:
        """Check, bind and apply one parameter value; the store and the binding change together or not."""
        value = check_value(self.params.definition(name), value)
        if value == self.binding.values[name]:
            return value
        if name.startswith("EST_") and self.armed:
            raise CommandError(f"{name} can change only while disarmed (the estimator restarts)")
        try:
            b = self.propose({name: value})
        except BindError as e:
            raise CommandError(f"{name} = {value!r} refused, the old value {self.binding.values[name]!r} stays: "
                               f"{e}") from None
        self._adopt(b)
        self._set(name, value)
        return value

    def _apply(self, kind: str, a: dict) -> object:
        self._validate(kind, a)  # again: the state may have changed since it was queued
        if kind == "param_set":
            return self._set_param(a["name"], a["value"])
        if kind == "arm":
            reason = self.prearm_failure()
            if reason:
                raise CommandError(f"arming refused: {reason}")
            self.operator_disarmed = False
            self._arm()
            return True
        if kind == "disarm":
            self.armed = False
            self.operator_disarmed = True  # auto-arming stays off until an operator arms again
            return True
        if kind == "controller":
            self._set_param("CTL_TYPE", CONTROLLER_KINDS.index(a["kind"]))
            return self.controller_kind
        if kind == "reset_adaptation":
            self.controller.reset()
            return True
        if kind == "setpoint":
            if a.get("roll_rad") is not None:
                self.ref_roll = float(a["roll_rad"])
            if a.get("pitch_rad") is not None:
                self.ref_pitch = float(a["pitch_rad"])
            if a.get("height_m") is not None:
                self.ref_height_m = float(a["height_m"])
            return {"roll_rad": self.ref_roll, "pitch_rad": self.ref_pitch, "height_m": self.ref_height_m}
        raise CommandError(f"command {kind!r} is not known")

    # --- arming ----------------------------------------------------------------------------------
    def prearm_failure(self) -> str | None:
        """The first failing pre-arm check, named; None when all pass."""
        if self.sensor_count == 0:
            return "sensors: no HIL_SENSOR received"
        if self.failsafe.active["sensor_timeout"]:
            return "sensors: sensor data timed out"
        if self.estimator_mode == "truth":
            if self.truth is None:
                return "estimator: truth mode but the simulator sends no ground truth (started with --no-truth?)"
        else:
            if self.gps_count == 0:
                return "estimator: no GPS fix yet"
            if not self.est.estimate().aligned:
                rep = self.est.alignment_report() if hasattr(self.est, "alignment_report") else ""
                return f"estimator: not aligned{' (' + str(rep) + ')' if rep else ''}"
        return None

    def _arm(self) -> None:
        if not self.armed:
            self.armed = True
            self._start_from = None
            self.controller.reset()

    def try_arm(self, why: str, t_s: float) -> None:
        reason = self.prearm_failure()
        if reason is None:
            self._arm()
            self.arm_refusal = None
            self.say(f"{_when(t_s)} armed ({why})")
        elif self.arm_refusal is None or reason.split(" (")[0] != self.arm_refusal.split(" (")[0]:
            self.arm_refusal = reason
            self.say(f"{_when(t_s)} arming refused: {reason}")

    # --- inputs ----------------------------------------------------------------------------------
    def on_phase(self, phase: int, t_s: float) -> None:
        if phase == self.phase:
            return
        prev, self.phase = self.phase, phase
        if phase == ch.PHASE_HOLD:
            self.est.set_held(True)
            if prev == ch.PHASE_FLIGHT:
                self.armed = self.armed and self.pc["COM_AUTO_ARM"] > 0.5
        elif phase == ch.PHASE_FLIGHT:
            self.est.set_held(False)
            self.release_usec = None  # set by the first flight sample
            self.controller.reset()
            self._arm_pending = ((self.cfg.arm == "release" or self.pc["COM_AUTO_ARM"] > 0.5) and not self.armed
                                 and not self.operator_disarmed)

    def on_gps(self, t_s: float, lat_deg: float, lon_deg: float, alt_m: float, vel_ned) -> None:
        if self.gps_origin is None:
            self.gps_origin = (lat_deg, lon_deg, alt_m)
        lat0, lon0, alt0 = self.gps_origin
        n = math.radians(lat_deg - lat0) * 6378137.0
        e = math.radians(lon_deg - lon0) * 6378137.0 * math.cos(math.radians(lat0))
        d = -(alt_m - alt0)
        self.gps_count += 1
        if self.estimator_mode != "truth":
            self.est.update_gps(t_s, (n, e, d), vel_ned)

    def on_truth(self, t_s: float, roll, pitch, yaw, p, q, r) -> None:
        self.truth = (roll, pitch, yaw, p, q, r)
        if self.estimator_mode == "truth":
            self.est.update_truth(t_s, roll, pitch, yaw, p, q, r)

    # --- the step --------------------------------------------------------------------------------
    def step(self, s: Sample) -> list[float]:
        """One control step on one sensor sample; returns the 16 controls (``after_reply`` does the rest)."""
        t0 = time.perf_counter()
        nominal = 1.0 / self.rate_hz
        if self.last_sensor_usec is None or s.time_usec <= self.last_sensor_usec:
            dt = nominal
        else:
            dt = (s.time_usec - self.last_sensor_usec) * 1e-6
            if not DT_BOUNDS[0] * nominal <= dt <= DT_BOUNDS[1] * nominal:
                dt = min(max(dt, DT_BOUNDS[0] * nominal), DT_BOUNDS[1] * nominal)
                self.dt_bounded += 1
        self.last_sensor_usec = s.time_usec
        self.sensor_count += 1
        if self.phase == ch.PHASE_FLIGHT and self.release_usec is None:
            self.release_usec = s.time_usec
        t_s = (s.time_usec - self.release_usec) * 1e-6 if self.release_usec is not None else -1.0
        self.process_commands(t_s)
        if self.estimator_mode != "truth":
            self.est.update_imu(s.time_usec * 1e-6, s.gyro, s.accel, s.mag, s.baro_alt_m)
        if self._arm_pending:  # at release: on this very sample, once it has been taken in
            self._arm_pending = False
            self.try_arm("release", t_s)
        if (self.pc["COM_AUTO_ARM"] > 0.5 and not self.armed and not self.operator_disarmed
                and self.sensor_count % 100 == 0):
            self.try_arm("auto", t_s)
        e = self.est.estimate()
        # MAVLink (NED/FRD) -> the paper's frame for the control laws
        roll, pitch, yaw = euler_ned_to_paper(e.roll, e.pitch, e.yaw)
        p_rate, q_rate, r_rate = vec_ned_to_paper(e.p, e.q, e.r)
        self.att_paper = (roll, pitch, yaw)
        self.rates_paper = (p_rate, q_rate, r_rate)
        ref_roll, ref_pitch = self.ref_roll, self.ref_pitch
        v_z = 0.0
        pc = self.pc
        hold_h = pc["HGT_HOLD_EN"] > 0.5
        hold_v = pc["VEL_HOLD_EN"] > 0.5
        if (hold_h or hold_v) and self.estimator_mode != "truth":
            ref_roll, ref_pitch, v_z = self._outer_loops(e, hold_h, hold_v)
        self.eff_ref = (ref_roll, ref_pitch)
        self._monitors(t_s, roll, pitch)
        if self.armed:
            try:
                if self._start_from is not None:  # a switch of law: bumpless where the mathematics allows
                    self.bumpless_switch = self.controller.start_from(
                        *self._start_from, roll, pitch, p_rate, q_rate, ref_roll, ref_pitch, dt=dt)
                    self._start_from = None
                v_roll, v_pitch = self.controller.update(dt, roll, pitch, p_rate, q_rate, ref_roll, ref_pitch)
                cmd = self.mixer.mix(v_roll, v_pitch, v_z)
            except ValueError as err:  # a non-finite estimate: the law refuses it and keeps its state
                msg = self.failsafe.set("estimator", True, t_s, str(err)[:120])
                if msg:
                    self.say(msg)
                v_roll = v_pitch = 0.0
                cmd = self.last_cmd
            if self.failsafe.any:
                cmd = self._failsafe_output(cmd)
            if not (-CMD_LIMIT_RAD_S < cmd[0] < CMD_LIMIT_RAD_S and -CMD_LIMIT_RAD_S < cmd[1] < CMD_LIMIT_RAD_S
                    and -CMD_LIMIT_RAD_S < cmd[2] < CMD_LIMIT_RAD_S):  # also false for NaN
                cmd = tuple(min(max(c, -CMD_LIMIT_RAD_S), CMD_LIMIT_RAD_S) if c == c else 0.0 for c in cmd)
                self.cmd_limited += 1
        else:
            v_roll = v_pitch = 0.0
            cmd = (0.0, 0.0, 0.0)
        self.last_v = (v_roll, v_pitch, v_z)
        self.last_cmd = cmd
        controls = [0.0] * ch.N_CONTROLS
        controls[0] = ch.fan_channel(cmd[0])
        controls[1] = ch.fan_channel(cmd[1])
        controls[2] = ch.fan_channel(cmd[2])
        self._compute_s = time.perf_counter() - t0
        self._row_ctx = (s, t_s, e, roll, pitch, p_rate, q_rate, ref_roll, ref_pitch, cmd)
        return controls

    def after_reply(self, row) -> None:
        """What the step does not need before its reply: the estimator's deferred covariance step, and
        the flight-log row (``row`` may be None). Called by the loop once the reply is sent."""
        self.est.post_step()
        if row is not None:
            self._fill_row(row, *self._row_ctx)

    def _outer_loops(self, e, hold_h: bool, hold_v: bool):
        """Height hold (through v_z) and horizontal velocity hold (attitude references), paper's frame."""
        P = self.pc
        ref_roll, ref_pitch, v_z = self.ref_roll, self.ref_pitch, 0.0
        vx, vy, vz = vec_ned_to_paper(*e.vel_ned)
        if hold_h:
            z_up = vec_ned_to_paper(*e.pos_ned)[2]
            if self.ref_height_m is None:
                self.ref_height_m = z_up + 0.0  # (no negative zero in telemetry)
            v_z = P["HGT_KP"] * (self.ref_height_m - z_up) - P["HGT_KD"] * vz
            v_z = max(-3.0, min(3.0, v_z)) / max(self.loop_gain, 1e-6)
        if hold_v and self.ref_roll == 0.0 and self.ref_pitch == 0.0:
            # velocity hold, while no attitude setpoint is given (an attitude setpoint flies that attitude;
            # setting roll and pitch back to 0 resumes the velocity hold). Velocity in the heading frame
            # (x forward, y left): pitching nose down (theta > 0 in the paper's frame) accelerates forward,
            # rolling right (phi > 0) accelerates to the right (-y)
            yaw = self.att_paper[2]
            cy, sy = math.cos(yaw), math.sin(yaw)
            fwd = cy * vx + sy * vy
            left = -sy * vx + cy * vy
            kp, lim = P["VEL_KP"], P["VEL_MAX_TILT"]
            ref_pitch = max(-lim, min(lim, self.ref_pitch - kp * fwd))
            ref_roll = max(-lim, min(lim, self.ref_roll + kp * left))
        return ref_roll, ref_pitch, v_z

    def _monitors(self, t_s: float, roll: float, pitch: float) -> None:
        P = self.pc
        fs = self.failsafe
        if self.cfg.attitude_failsafe and P["FS_ATT_EN"] > 0.5 and self.phase == ch.PHASE_FLIGHT:
            lim = P["FS_ATT_MAX"]
            msg = fs.set("attitude", max(abs(roll), abs(pitch)) > lim, t_s, f"tilt beyond {lim:g} rad")
            if msg:
                self.say(msg)
        if (self.cfg.estimator_failsafe and P["FS_EST_EN"] > 0.5 and self.estimator_mode != "truth"
                and self.phase == ch.PHASE_FLIGHT):
            lim = P["FS_EST_MAX"]
            val = self.est.innovation_check()
            msg = fs.set("estimator", val > lim, t_s, f"normalised innovation {val:.3g} > {lim:g}")
            if msg:
                self.say(msg)

    def truth_paper(self) -> tuple[float, float, float] | None:
        """The simulator's attitude (roll, pitch, yaw) in the paper's frame, when it sends it."""
        if self.truth is None:
            return None
        return euler_ned_to_paper(*self.truth[0:3])

    def run_time_s(self) -> float:
        """Time of the last sample since release (negative before it)."""
        if self.release_usec is None or self.last_sensor_usec is None:
            return -1.0
        return (self.last_sensor_usec - self.release_usec) * 1e-6

    def sensor_timeout(self, tripped: bool, t_s: float, waited_s: float) -> None:
        msg = self.failsafe.set("sensor_timeout", tripped, t_s, f"no HIL_SENSOR for {waited_s:.3f} s")
        if msg:
            self.say(msg)

    def _failsafe_output(self, cmd):
        action = ACTIONS.get(int(self.pc["FS_ACTION"]), "zero")
        if action == "zero":
            return (0.0, 0.0, 0.0)
        if action == "trim":
            return self.mixer.trim_rad_s
        return self.last_cmd

    def failsafe_controls(self) -> list[float]:
        """What to send unsolicited while sensor data is missing (real time)."""
        cmd = self._failsafe_output(self.last_cmd) if self.armed else (0.0, 0.0, 0.0)
        controls = [0.0] * ch.N_CONTROLS
        for i in range(3):
            controls[i] = ch.fan_channel(cmd[i])
        return controls

    def _fill_row(self, r, s, t_s, e, roll, pitch, p_rate, q_rate, ref_roll, ref_pitch, cmd) -> None:
        r[IDX["t_s"]] = t_s
        r[IDX["time_usec"]] = s.time_usec
        r[IDX["phase"]] = self.phase
        r[IDX["armed"]] = 1.0 if self.armed else 0.0
        r[IDX["failsafe"]] = 1.0 if self.failsafe.any else 0.0
        r[IDX["controller"]] = 0.0 if self.controller_kind == "sac" else 1.0
        r[IDX["est_roll_rad"]] = roll
        r[IDX["est_pitch_rad"]] = pitch
        r[IDX["est_yaw_rad"]] = self.att_paper[2]
        r[IDX["est_p_rad_s"]] = p_rate
        r[IDX["est_q_rad_s"]] = q_rate
        if self.truth is not None:
            tr, tp, _ = self.truth_paper()
            r[IDX["truth_roll_rad"]] = tr
            r[IDX["truth_pitch_rad"]] = tp
            r[IDX["est_err_rad"]] = math.hypot(roll - tr, pitch - tp)
        else:
            r[IDX["truth_roll_rad"]] = r[IDX["truth_pitch_rad"]] = r[IDX["est_err_rad"]] = math.nan
        r[IDX["ref_roll_rad"]] = ref_roll
        r[IDX["ref_pitch_rad"]] = ref_pitch
        st = self.controller.status()
        sr, sp = st["roll"], st["pitch"]
        r[IDX["ya_roll"]] = sr.get("y_a", math.nan)
        r[IDX["ya_pitch"]] = sp.get("y_a", math.nan)
        kr, kp = sr.get("k"), sp.get("k")
        r[IDX["k_roll"]] = kr if kr is not None else math.nan
        r[IDX["k_pitch"]] = kp if kp is not None else math.nan
        r[IDX["v_roll"]], r[IDX["v_pitch"]], r[IDX["v_z"]] = self.last_v
        r[IDX["k_bound_active"]] = 1.0 if (sr.get("bound_active") or sp.get("bound_active")) else 0.0
        r[IDX["cmd0_rad_s"]], r[IDX["cmd1_rad_s"]], r[IDX["cmd2_rad_s"]] = cmd
        r[IDX["compute_us"]] = self._compute_s * 1e6

    def mode_flags(self) -> tuple[int, int]:
        mode = ch.MODE_FLAG_HIL_ENABLED | (ch.MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        flags = ch.FLAG_LOCKSTEP if self.lockstep else 0
        return mode, flags
