"""The simulator's world, apart from its link and its clocks: one vehicle's state, the sensors that see it, its
battery, the phases of a run (hold, flight), the disturbance, the ground, and the checks that end a run that
diverged.

The process shell (``simulator/app.py``) owns the link and both clocks: it asks the world for the readings of
step k (:meth:`World.readings`), hands it the command that answers them (:meth:`World.command`), and steps it
(:meth:`World.integrate`, :meth:`World.advance_phase`). Nothing here knows of sockets or wall time, so what
happens to the vehicle is one place, whatever the link does.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from protocols import channels as ch
from protocols.columnlog import ColumnLog
from protocols.frames import euler_paper_to_ned, euler_to_quat, quat_paper_to_ned, quat_to_euler, vec_paper_to_ned
from protocols.kinds import ExitCode, Kinematics
from simulator import config as simconfig
from simulator.battery import Battery, BatteryState, air_density
from simulator.config import LOG_COLUMNS
from simulator.faults.effects import FaultEffects
from simulator.faults.timeline import Event, Timeline
from simulator.integrate import advance
from simulator.models import P_LAG
from simulator.sensors import NO_CONTACT, SensorSuite, isa, truth_euler_paper
from simulator.vehicle import EULER, POS, QUAT, RATES, ROTOR, VEL, initial_state, rotor_speeds


class StopRun(Exception):
    """The run ended early; ``reason`` says why."""

    def __init__(self, reason: str, code: ExitCode) -> None:
        super().__init__(reason)
        self.reason, self.code = reason, code


class Truth(NamedTuple):
    """The ground truth of one step, NED / FRD: ``euler`` only under the paper's kinematics (unwrapped)."""

    quat: tuple
    rates: tuple
    lat: float
    lon: float
    alt: float
    vel: tuple
    euler: tuple | None


class Readings(NamedTuple):
    """What the sensors read at step k (body FRD, NED), what the GPS reads every ``gps_div`` steps
    ((lat, lon, alt, velocity NED) or None), the truth (None without ``truth``), and the battery every
    ``battery_div`` steps (or None)."""

    t_us: int
    acc: tuple
    gyro: tuple
    mag: tuple
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float
    gps: tuple | None
    truth: Truth | None
    battery: BatteryState | None
    fields: int = ch.SENSOR_ALL  # HIL_SENSOR's fields_updated (the IMU's bits cleared while it drops out)


#: Makes a named tuple from a tuple of all its fields, without the Python-level ``__new__`` of its class (the
#: same object, at half the cost): for the readings and the truth, made at every step.
_tuple_new = tuple.__new__
_FAN0, _FAN1, _FAN2 = ch.FAN_CHANNELS  # the channel map, looked up once (World.command, at every step)
_TILT1, _TILT2 = ch.TILT_CHANNELS


class World:
    """One vehicle, its sensors and the phases of its run; stepped one sensor step at a time."""

    def __init__(self, cfg: simconfig.SimConfig, *, duration_s: float, seed: int, log: ColumnLog | None = None,
                 say: Callable[[str], None] = print) -> None:
        self.cfg = cfg
        self.duration_s = duration_s
        self.vp = cfg.vehicle
        self.p = self.vp.as_array()
        self.dt = 1.0 / cfg.sensor_rate_hz
        self.dt_us = int(round(1e6 / cfg.sensor_rate_hz))
        self._substeps = cfg.substeps  # a property of the configuration, computed at each read
        self.sensors = SensorSuite(cfg.sensors, cfg.sensor_rate_hz, seed)
        self.gps_div = int(round(cfg.sensor_rate_hz / cfg.sensors.gps_rate_hz))
        self.battery_div = int(round(cfg.sensor_rate_hz / cfg.battery.rate_hz))
        pressure, temperature = isa(cfg.sensors.home_alt_amsl_m + cfg.start_altitude_m)
        self.battery = Battery(cfg.battery, air_density(pressure, temperature), self.vp.alpha)
        self._omega = np.zeros(3)  # the rotor speeds the power is drawn at (reused, no allocation per step)
        self._cut_off = False
        self.log = log
        self.say = say
        self._paper = self.vp.kinematics == Kinematics.PAPER
        self._disturbed = False
        self._reset_vehicle(full=True)
        self.timeline = Timeline(cfg.events)
        self.timeline.on_change = self._fault_changed
        self.effects = FaultEffects(self.p, cfg.sensors.gyro_noise_density * math.sqrt(cfg.sensor_rate_hz), seed)
        self.u = np.zeros(8)
        self.u[0:3] = cfg.initial.rotor_rad_s
        # [simulator.actuators] delay_steps: the commands not yet applied, oldest first (the initial one before)
        self._delayed = deque([tuple(self.u[0:5])] * cfg.delay_steps) if cfg.delay_steps else None
        self.contact_acc = np.zeros(3)  # the ground's acceleration over the last step (paper's world frame)
        self._warm_up()
        self.phase = ch.PHASE_WAITING
        self.phase_epoch = 0  # counts the starts of a phase (a new session's hold too): each is announced
        self.k = 0  # sensor steps sent
        self.flight_k = 0  # steps integrated since release
        self.hold_k = 0

    # --- the vehicle -----------------------------------------------------------------------------------
    resting = False  # on the ground, the support force holding the vehicle up (set by each step)

    def _reset_vehicle(self, full: bool) -> None:
        i = self.cfg.initial
        pos = (0.0, 0.0, self.cfg.start_altitude_m) if full else tuple(self.x[POS:POS + 3])
        self.x = initial_state(self.vp, i.roll_rad, i.pitch_rad, i.yaw_rad, position_m=pos,
                               velocity_m_s=i.velocity_m_s if full else (0, 0, 0),
                               rates_rad_s=i.rates_rad_s if full else (0, 0, 0), rotor_rad_s=i.rotor_rad_s)

    def _warm_up(self) -> None:
        """Load the compiled kernels now, not on the first step (real time would see a 0.5 s gap)."""
        advance(0.0, self.x.copy(), self.u.copy(), self.p, self.dt, self._substeps)
        rotor_speeds(self.x, self.u, self.p, self._omega)  # the battery's, called on its own
        SensorSuite(self.cfg.sensors, self.cfg.sensor_rate_hz, 0).imu(self.x, self.u, self.p, False)

    def run_time_s(self) -> float:
        return self.flight_k * self.dt

    def clock_s(self) -> float | None:
        """The run's clock as the log has it: negative in the hold, from release in flight; None while waiting."""
        if self.phase == ch.PHASE_WAITING:
            return None
        if self.phase == ch.PHASE_HOLD:
            return -(self._hold_steps_total() - self.hold_k) * self.dt
        return self.run_time_s()

    # --- what the sensors read, what the autopilot commands ------------------------------------------------
    def readings(self) -> Readings:
        """The sensors at step k (one draw of the noise: call once per step, resends reuse what it gave)."""
        x, p, k = self.x, self.p, self.k
        held = self.phase == ch.PHASE_HOLD
        # held: the IMU feels the support force, not the thrust alone; resting on the ground, the forces of
        # flight and the ground's (at rest that is the support force; at a touchdown, the impact)
        s = self.sensors.imu(x, self.u, p, held, self.contact_acc if self.resting else NO_CONTACT).tolist()
        acc = vec_paper_to_ned(s[0], s[1], s[2])  # body FLU -> FRD
        gyro = vec_paper_to_ned(s[3], s[4], s[5])
        mag = vec_paper_to_ned(s[6], s[7], s[8])
        gps = self.sensors.gps(x) if k % self.gps_div == 0 else None
        fields = ch.SENSOR_ALL
        if self.effects.any:
            acc, gyro, mag, s[9], s[10], gps, fields = self.effects.sensors(acc, gyro, mag, s[9], s[10], gps,
                                                                            self.clock_s() or 0.0)
        else:
            self.effects.keep_imu(acc, gyro, mag)
        truth = None
        if self.cfg.truth:
            xl = x.tolist()
            lat, lon, alt = self.sensors.geodetic(xl)
            vel_ned = vec_paper_to_ned(xl[VEL], xl[VEL + 1], xl[VEL + 2])
            rates = (0.0, 0.0, 0.0) if held else vec_paper_to_ned(xl[RATES], xl[RATES + 1], xl[RATES + 2])
            if self._paper:
                roll, pitch, yaw = xl[EULER], xl[EULER + 1], xl[EULER + 2]
                q = quat_paper_to_ned(*euler_to_quat(roll, pitch, yaw))
                eul = euler_paper_to_ned(roll, pitch, yaw)
            else:
                q = quat_paper_to_ned(xl[QUAT], xl[QUAT + 1], xl[QUAT + 2], xl[QUAT + 3])
                eul = None
            truth = _tuple_new(Truth, (q, rates, lat, lon, alt, vel_ned, eul))
        battery = self.battery.state() if k % self.battery_div == 0 else None
        return _tuple_new(Readings, (k * self.dt_us, acc, gyro, mag, s[9], s[10], s[11], gps, truth, battery, fields))

    def command(self, c) -> None:
        """Take the channels of a HIL_ACTUATOR_CONTROLS (already checked finite) as the command in force."""
        u, fan, tilt = self.u, ch.fan_command, ch.TILT_SCALE_RAD
        cmd = (fan(c[_FAN0]), fan(c[_FAN1]), fan(c[_FAN2]), c[_TILT1] * tilt, c[_TILT2] * tilt)
        if self._delayed is not None:  # a command delay: the one taken delay_steps commands ago is applied
            self._delayed.append(cmd)
            cmd = self._delayed.popleft()
        u[0:5] = cmd
        if self.effects.any:  # a stuck fan, a tilt servo's zero
            self.effects.command(u)
        if self.battery.empty:  # the pack has cut off: nothing reaches the rotors
            u[0:3] = 0.0

    # --- faults ------------------------------------------------------------------------------------------
    def fault_boundary(self) -> None:
        """The step boundary of the faults (before the readings of step k): the timeline's starts and ends,
        then what the active faults do to the plant over this step."""
        tl, fx = self.timeline, self.effects
        tl.boundary(self.clock_s(), self.k)
        if tl.changed:
            tl.changed = False
            fx.refresh(tl.active, self.p, self.x, self.u)
        if fx.torque:
            fx.plant(self.p, self.run_time_s())

    def _fault_changed(self, what: str, e: Event) -> None:
        t = e.start_s if what == "start" else e.end_s
        why = f", {e.ended_by}" if what == "end" else ""
        self.say(f"fault {e.text()} {'started' if what == 'start' else 'ended'} at t={t:.3f} s "
                 f"(step {self.k}{why})")

    def cut_thrust(self) -> None:
        """The stale action 'zero': no thrust until a command comes again."""
        self.u[0:3] = 0.0

    # --- stepping ----------------------------------------------------------------------------------------
    def start(self) -> None:
        """The autopilot is there: step 1, in the hold phase (or in flight at once without one)."""
        self.k = 1
        self.phase = ch.PHASE_HOLD if self._hold_steps_total() > 0 else ch.PHASE_FLIGHT
        self.phase_epoch += 1

    def integrate(self) -> None:
        """Advance one sensor step (in flight), then apply ground and bounds."""
        if self.phase != ch.PHASE_FLIGHT:
            return
        if not self._disturbed and self.run_time_s() >= self.cfg.disturbance_start_s:
            self.u[5:8] = 0.0 if self.battery.empty else self.cfg.disturbance_rad_s
            self._disturbed = True
        self._draw_battery()
        x = advance(self.k * self.dt, self.x, self.u, self.p, self.dt, self._substeps)
        if self._cut_off:  # emptied on this step: a command held from now on is held at zero
            self._cut_off = False
            self.u[0:3] = 0.0
            self.u[5:8] = 0.0
        xl = x.tolist()  # the checks below read Python floats: a numpy element read costs several times more
        self.resting = self.cfg.ground and xl[POS + 2] < 0.0
        if self.resting:
            # resting on the ground: no sinking, no sliding, and (on its legs) no turning; what the ground
            # took out of the velocity over the step is its force, for the accelerometer (readings)
            x[POS + 2] = 0.0
            if x[VEL + 2] < 0.0:
                np.multiply(x[VEL:VEL + 3], -1.0 / self.dt, out=self.contact_acc)
                x[VEL:VEL + 3] = 0.0
            else:
                self.contact_acc[:] = 0.0
            x[RATES:RATES + 3] = 0.0
            xl = x.tolist()
        self.x = x
        self.flight_k += 1
        self._check(x, xl)

    def _draw_battery(self) -> None:
        """The pack delivers the rotors' power over this step (``simulator/battery.py``). The step that empties
        it still flies with its command; from the next one on the rotors get nothing (zero commands, no
        disturbance on them either), so that the log's commands are always what the physics used."""
        b = self.battery
        if b.empty:
            return
        w, om = self._omega, self.vp.omega_max_rad_s
        rotor_speeds(self.x, self.u, self.p, w)  # what the thrust of this step is made from
        w0, w1, w2 = w.tolist()  # saturated to 0 .. om (as min(max(w, 0), om), at a fraction of its cost)
        w0 = 0.0 if w0 < 0.0 else w0
        w1 = 0.0 if w1 < 0.0 else w1
        w2 = 0.0 if w2 < 0.0 else w2
        omega = (om if w0 > om else w0, om if w1 > om else w1, om if w2 > om else w2)
        if b.draw(b.power_w(omega), self.dt, self.run_time_s()):
            self.say(f"battery empty at t={self.run_time_s():.3f} s: the pack cuts off, the rotors stop")
            self._cut_off = True

    def _check(self, x, xl: list) -> None:
        """End a run whose state ``x`` (``xl``: the same as a list) is no longer finite, or (paper's kinematics)
        whose angles ran away."""
        if not math.isfinite(sum(xl)):  # NaN and inf propagate through the sum
            bad = [LOG_COLUMNS[2 + i] for i in range(len(x)) if not math.isfinite(x[i])]
            raise StopRun(f"state not finite ({', '.join(bad[:4])})", ExitCode.DIVERGED)
        if self._paper:
            big = abs(xl[EULER])  # the largest of the three, as max() (at a fraction of its cost)
            e = abs(xl[EULER + 1])
            big = e if e > big else big
            e = abs(xl[EULER + 2])
            big = e if e > big else big
            if big > self.cfg.max_angle_rad:
                raise StopRun(f"angle beyond {self.cfg.max_angle_rad:g} rad ({big:.4g})", ExitCode.DIVERGED)

    def _hold_steps_total(self) -> int:
        return int(round(self.cfg.hold_s * self.cfg.sensor_rate_hz))

    def advance_phase(self) -> bool:
        """Phase bookkeeping after a step; returns False when the run is over."""
        if self.phase == ch.PHASE_HOLD:
            self.hold_k += 1
            if self.hold_k >= self._hold_steps_total():
                self.phase = ch.PHASE_FLIGHT
                self.phase_epoch += 1
                self.say(f"released at step {self.k + 1}")
        elif self.phase == ch.PHASE_FLIGHT and self.duration_s > 0 and self.flight_k >= round(
                self.duration_s * self.cfg.sensor_rate_hz):
            return False
        return True

    def back_to_hold(self) -> None:
        """A new autopilot session with ``hold_on_new_session``: held again where the vehicle is, at rest."""
        self._reset_vehicle(full=False)
        self.phase = ch.PHASE_HOLD if self._hold_steps_total() > 0 else ch.PHASE_FLIGHT
        self.hold_k = 0
        self.phase_epoch += 1

    def finish(self) -> None:
        self.timeline.finish(self.run_time_s(), self.k)
        self.log_row()  # the final state, at t = duration
        self.phase = ch.PHASE_FINISHED

    # --- the log --------------------------------------------------------------------------------------------
    def snapshot(self) -> tuple | None:
        """What the log row of this step needs: (t_s, phase, x_k, u_k as a list, battery_k, the faults' bits);
        written after the next send."""
        if self.log is None:
            return None
        t_s = -(self._hold_steps_total() - self.hold_k) * self.dt if self.phase == ch.PHASE_HOLD else self.run_time_s()
        b = self.battery
        return (t_s, self.phase, self.x, self.u.tolist(), (b.voltage_v, b.current_a, b.charge), self.effects.mask)

    def log_row(self, snap: tuple | None = None) -> None:
        """One row: the state x_k at t_k and the command u_k applied over [t_k, t_k+1].

        The row is made as a tuple of Python numbers, which the log copies into its ring in one assignment: a
        numpy element assignment costs several times a list's, and a row has some twenty of them."""
        if self.log is None:
            return
        if snap is None:
            snap = self.snapshot()
        t_s, phase, x, u, battery, faults = snap
        xl = x.tolist()
        if self._paper:  # the unwrapped angles, as sensors.truth_euler_paper has them
            roll, pitch, yaw = xl[EULER:EULER + 3]
            r33 = math.cos(pitch) * math.cos(roll)
        else:
            roll, pitch, yaw = quat_to_euler(*xl[QUAT:QUAT + 4])
            qx, qy = xl[QUAT + 1], xl[QUAT + 2]
            r33 = 1 - 2 * (qx * qx + qy * qy)
        r33 = r33 if r33 < 1.0 else 1.0  # clipped to -1 .. 1, as max(-1, min(1, r33)) (NaN to 1 as well)
        tilt = math.acos(r33 if r33 > -1.0 else -1.0)
        if self.p[P_LAG] > 0:
            w0, w1, w2 = xl[ROTOR:ROTOR + 3]
        else:
            w0, w1, w2 = u[0] + u[5], u[1] + u[6], u[2] + u[7]
        om = self.vp.omega_max_rad_s
        saturated = 1.0 if (w0 <= 0 or w0 >= om or w1 <= 0 or w1 >= om or w2 <= 0 or w2 >= om) else 0.0
        self.log.write((t_s, phase, *xl[0:13], roll, pitch, yaw, w0, w1, w2, *u[0:5], saturated, tilt, *battery,
                        faults))

    def progress(self) -> str:
        roll, pitch, _ = truth_euler_paper(self.x, self.p)
        return (f"{ch.PHASE_NAMES[self.phase]} t={self.run_time_s():7.2f}/{self.duration_s:g} s roll={roll:+.4f} "
                f"pitch={pitch:+.4f} z={self.x[2]:.1f} m")
