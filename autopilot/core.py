"""The autopilot's step: estimate -> outer loops -> attitude controller -> mixer -> outputs, plus arming,
failsafes and the one validated path for parameters and commands. No sockets, no clocks of its own."""

from __future__ import annotations

import functools
import math
import queue
import threading
import time
from dataclasses import dataclass, field

from autopilot.config import AutopilotConfig
from autopilot.control import Mixer, make_controller
from autopilot.control.stability import sac_gain_limit
from autopilot.estimator import make_estimator
from autopilot.failsafe import ACTIONS, Failsafe
from autopilot.flightlog import IDX
from autopilot.params import BY_NAME, ParamError, ParamStore, check_value
from protocols import channels as ch
from protocols.frames import euler_ned_to_paper, vec_ned_to_paper

CONTROLLERS = ("sac", "pid")


def _when(t_s: float) -> str:
    return "before release:" if t_s < 0 else f"t={t_s:.3f} s"


@functools.lru_cache(maxsize=64)
def _gain_limit(*args) -> float:
    return sac_gain_limit(*args)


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
        self.save_needed = threading.Event()  # set when parameters changed and the file must be written
        self._said = [0.0, 0, 0]  # rate limit of command messages: window start, count, suppressed
        self.command_log: list[tuple] = []
        self.controller_kind = cfg.controller
        self.estimator_mode = cfg.estimator
        self.est = self._make_estimator()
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
        self.k_limit = math.inf
        self._arm_pending = False
        self.operator_disarmed = False
        self.eff_ref = (0.0, 0.0)
        self.att_paper = (0.0, 0.0, 0.0)  # the estimate used by the laws, paper's frame
        self.rates_paper = (0.0, 0.0, 0.0)  # the reference the controller used last (after velocity hold), paper frame
        self.pc = dict(params.as_dict())  # the loop's copy of the parameters, refreshed at step boundaries
        self._rebuild()
        params.subscribe(self._on_param)
        self._param_dirty = False

    # --- construction from parameters ------------------------------------------------------------
    def _make_estimator(self):
        est = make_estimator("ekf" if self.estimator_mode == "imu" else "truth", **self._estimator_kwargs())
        est.defer_covariance = True  # the loop calls after_reply() -> est.post_step()
        return est

    def _estimator_kwargs(self) -> dict:
        if self.estimator_mode == "truth":
            return {}
        p = self.params
        return {"kinematics": self.kinematics, "gps_vel_std": p.get("EST_GPS_VEL_STD"),
                "gps_pos_std": p.get("EST_GPS_POS_STD"), "mag_std": p.get("EST_MAG_STD"),
                "gyro_noise": p.get("EST_GYR_NOISE"), "accel_noise": p.get("EST_ACC_NOISE"),
                "gyro_bias_rw": p.get("EST_GBIAS_RW")}

    def _rebuild(self, keep_state: bool = False) -> None:
        """(Re)build mixer and controller from the parameter store."""
        values = dict(self.params.as_dict())
        self.mixer = Mixer.from_params(values)
        self.loop_gain = self.mixer.loop_gain()  # of the believed plant under D; kept with the mixer
        self.k_limit = self._auto_k_limit(values)
        if values["SAC_K_MAX"] <= 0:
            values["SAC_K_MAX"] = self.k_limit
        if keep_state and getattr(self, "controller", None) is not None:
            return
        self.controller = make_controller(self.controller_kind, values, rate_hz=self.rate_hz,
                                          delay_samples=self.delay_samples)

    def _auto_k_limit(self, v: dict, mixer: Mixer | None = None) -> float:
        """The adaptation bound: SAC_KMAX_MRG of the discrete stability limit at this rate and delay."""
        try:
            lim = _gain_limit(self.rate_hz, self.delay_samples, (mixer or self.mixer).loop_gain(), v["SAC_KP"],
                                 v["SAC_KI"], v["SAC_KD"], v["SAC_PFC_Q"], v["SAC_PFC_P"])
        except Exception as e:  # a limit that cannot be computed must not stop the vehicle
            self.say(f"could not compute the stability limit of K ({e}); the bound stays at SAC_K_MAX")
            return math.inf
        return v["SAC_KMAX_MRG"] * lim

    def _on_param(self, name: str, old, new) -> None:
        self._param_dirty = True

    def _switch_controller(self, kind: str) -> None:
        if kind != self.controller_kind:
            self.controller_kind = kind
            self._rebuild()

    def _precompute_limit(self, name: str, value) -> None:
        """Compute (and cache) the stability limit a gain change will need, on the caller's thread, so the
        control loop does not spend milliseconds on it at the step boundary."""
        if not (name.startswith("SAC_") or name.startswith("VEH_") or name.startswith("CTL_")):
            return
        values = dict(self.params.as_dict())
        values[name] = value
        try:
            self._auto_k_limit(values, Mixer.from_params(values))
        except Exception:
            pass

    def _apply_param_change(self) -> None:
        """Bumpless: gains go to the running controller; the model and trim rebuild the mixer."""
        self._param_dirty = False
        values = self.params.as_dict()
        self.pc = dict(values)
        self._switch_controller(CONTROLLERS[int(values["CTL_TYPE"])])
        mode = ("imu", "truth")[int(values["EST_MODE"])]
        if mode != self.estimator_mode and not self.armed:
            self.estimator_mode = mode
            self.est = self._make_estimator()
            self.est.set_held(self.phase == ch.PHASE_HOLD)
            self.say(f"estimator switched to {mode}")
        self.mixer = Mixer.from_params(values)
        self.loop_gain = self.mixer.loop_gain()
        self.k_limit = self._auto_k_limit(values)
        kmax = values["SAC_K_MAX"] if values["SAC_K_MAX"] > 0 else self.k_limit
        if self.controller_kind == "sac":
            self.controller.set_gains(kp=values["SAC_KP"], ki=values["SAC_KI"], kd=values["SAC_KD"],
                                      gamma=values["SAC_GAMMA"], sigma=values["SAC_SIGMA"],
                                      pfc_q=values["SAC_PFC_Q"], pfc_p=values["SAC_PFC_P"], k_max=kmax,
                                      k0=values["SAC_K0"],
                                      dead_zone=values["SAC_DEADZONE"])
        else:
            self.controller.set_gains(kp=values["PID_KP"], ki=values["PID_KI"], kd=values["PID_KD"])

    # --- commands (from zenoh, the MAVLink GCS link, the CLI): one validated path -----------------
    def submit(self, kind: str, /, source: str = "local", **args) -> Pending:
        """Queue a command for the next step boundary; validates what can be validated at once."""
        p = Pending(kind, args, source)
        try:
            self._validate(kind, args)
            if kind == "param_set":
                self._precompute_limit(args["name"], args["value"])
        except (CommandError, ParamError) as e:
            p.error = str(e)
            p.done.set()
            return p
        self.commands.put(p)
        return p

    def _validate(self, kind: str, a: dict) -> None:
        if kind == "param_set":
            name = a.get("name")
            if not isinstance(name, str):
                raise CommandError(f"parameter name {name!r} is not accepted; accepted: a parameter name (text)")
            if name not in BY_NAME:
                self.params.definition(name)  # raises ParamError naming close matches
            check_value(BY_NAME[name], a.get("value"))
        elif kind == "controller":
            if a.get("kind") not in CONTROLLERS:
                raise CommandError(f"controller {a.get('kind')!r} is not known; accepted: sac, pid")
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
                if self.params.get("HGT_HOLD_EN") < 0.5:
                    raise CommandError("setpoint height_m refused: height hold is off (set HGT_HOLD_EN = 1)")
        elif kind not in ("arm", "disarm", "reset_adaptation"):
            raise CommandError(f"command {kind!r} is not known; accepted: arm, disarm, controller, "
                               f"reset_adaptation, setpoint, param_set")

    def process_commands(self, t_s: float) -> None:
        """Apply every queued command at this step boundary, and log it."""
        if self.commands.empty() and not self._param_dirty:
            return
        while True:
            try:
                p = self.commands.get_nowait()
            except queue.Empty:
                break
            try:
                p.result = self._apply(p.kind, p.args)
            except (CommandError, ParamError, ValueError) as e:
                p.error = str(e)
            self.command_log.append((t_s, p.source, p.kind, dict(p.args), p.error or "ok"))
            self._say_command(f"t={t_s:.3f} s {p.source}: {p.kind} {p.args} -> {p.error or 'ok'}")
            p.done.set()
        if self._param_dirty:
            self._apply_param_change()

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

    def _apply(self, kind: str, a: dict) -> object:
        if kind == "param_set":
            if a["name"] == "EST_MODE" and a["value"] != self.params.get("EST_MODE"):
                if self.armed:
                    raise CommandError("EST_MODE can change only while disarmed (the estimator restarts)")
            # stored now; written to disk by the saver thread, never by the control loop
            value = self.params.set(a["name"], a["value"], persist=False)
            self.save_needed.set()
            return value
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
            self._switch_controller(a["kind"])
            if self.params.get("CTL_TYPE") != CONTROLLERS.index(a["kind"]):
                self.params.set("CTL_TYPE", CONTROLLERS.index(a["kind"]))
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
                self.armed = False if self.cfg.arm != "auto" else self.armed
        elif phase == ch.PHASE_FLIGHT:
            self.est.set_held(False)
            self.release_usec = None  # set by the first flight sample
            self.controller.reset()
            self._arm_pending = self.cfg.arm in ("release", "auto") and not self.armed and not self.operator_disarmed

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
        if self.last_sensor_usec is None or s.time_usec <= self.last_sensor_usec:
            dt = 1.0 / self.rate_hz
        else:
            dt = (s.time_usec - self.last_sensor_usec) * 1e-6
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
        if self.cfg.arm == "auto" and not self.armed and not self.operator_disarmed and self.sensor_count % 100 == 0:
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
        action = ACTIONS.get(int(self.params.get("FS_ACTION")), "zero")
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
