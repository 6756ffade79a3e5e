"""What the core tells the rest of the autopilot: one frozen record per step, and a status on demand (what
travels between the stages of the step, the sample in among them, is ``messages.py``).

:class:`StepRecord` is made once per step, after the reply to the simulator, and kept as the core's
``latest``: the flight log, the zenoh telemetry, the MAVLink streams and the health file all read it (as a
uORB topic in PX4); nobody reads the core's attributes. :class:`CoreStatus` is what changes slowly
(arming, failsafes, counters), built when a link asks for it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from autopilot.commander.battery import BatteryRecord
from autopilot.messages import StepContext
from protocols import channels as ch
from protocols.frames import euler_ned_to_paper


def when(t_s: float) -> str:
    """A step's time in messages: since release, or before it."""
    return "before release:" if t_s < 0 else f"t={t_s:.3f} s"


class StepRecord(NamedTuple):
    """What happened in one step. Angles in rad and rates in rad/s in the paper's frame unless named
    ``_ned`` (MAVLink: NED / body FRD); None where a quantity does not apply (K of the PID, the truth when
    the simulator sends none)."""

    time_usec: int
    t_s: float  # since release; -1 before it
    phase: int
    armed: bool
    failsafe: bool  # any monitor tripped
    controller: str  # 'sac' or 'pid'
    estimator: str  # 'imu' or 'truth'
    roll: float  # the estimate the laws used
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    height_m: float  # of the estimate, up
    tilt_std: float
    aligned: bool
    attitude_ned: tuple  # (roll, pitch, yaw) NED
    rates_frd: tuple  # (p, q, r) body FRD
    quaternion_ned: tuple  # (w, x, y, z) body FRD -> world NED
    truth_roll: float | None
    truth_pitch: float | None
    est_err: float | None  # |estimate - truth| of roll and pitch
    ref_roll: float  # the operator's reference
    ref_pitch: float
    ctl_ref_roll: float  # what the attitude law followed (after the velocity hold)
    ctl_ref_pitch: float
    ref_height_m: float | None
    y_a_roll: float | None
    y_a_pitch: float | None
    k_roll: float | None
    k_pitch: float | None
    k_bound_active: bool
    k_bound: float | None  # the bound of K in force on the axes (control/gain_bound.py); None for the PID
    v_roll: float
    v_pitch: float
    v_z: float
    cmd: tuple  # rotor speed commands (rad/s), fans 0..2
    compute_us: float
    landed_state: int  # the land detector's, numbered as MAV_LANDED_STATE (land_detector.LandedState)
    flight_mode: str  # protocols.kinds.FlightMode
    battery: BatteryRecord  # as the last BATTERY_STATUS left it (battery.UNKNOWN before the first)
    pos_ned: tuple = (0.0, 0.0, 0.0)  # of the estimate, m from home (north, east, down)
    vel_ned: tuple = (0.0, 0.0, 0.0)  # of the estimate, m/s
    home: tuple | None = None  # (lat_deg, lon_deg, alt_m) of the local frame's origin; None before the first fix
    gps: tuple | None = None  # the last HIL_GPS received: (lat_deg, lon_deg, alt_m, vel_ned m/s); None before one
    gps_count: int = 0  # HIL_GPS fixes received
    tilt_cmd: tuple = ch.TILTS_HELD_RAD  # the tilts commanded of fans 1 and 2 (rad): the laws hold them at 0


class CoreStatus(NamedTuple):
    """The core's slowly changing state, for status messages and health."""

    armed: bool
    phase: int
    controller: str
    estimator: str
    aligned: bool
    prearm_failure: str | None  # the first failing pre-arm check, or None
    arm_refusal: str | None  # why the last automatic arming was refused
    failsafe: tuple  # names of the tripped monitors
    failsafe_trips: int
    failsafe_trips_by: dict  # monitor -> trips so far
    sensor_timeout: bool
    estimator_fault: bool
    attitude_fault: bool
    sensor_count: int
    gps_count: int
    height_hold: bool
    velocity_hold: bool
    lockstep: bool
    rate_hz: float
    kinematics: str
    commands_applied: int
    commands_refused: int
    dt_bounded: int
    cmd_limited: int
    notices: tuple  # start-up warnings
    k_max: float | None  # the binding's bound of K (None: the SAC cannot be bound); in flight see gain_bound
    k_limit: float | None  # SAC_KMAX_MRG x the stability limit (None: cannot be computed)
    trim_rad_s: tuple
    run_time_s: float  # time of the last sample since release (-1 before it)
    landed_state: int  # land_detector.LandedState (MAV_LANDED_STATE)
    flight_mode: str  # protocols.kinds.FlightMode
    home: tuple | None  # (lat_deg, lon_deg, alt_m) of the local frame's origin; None before the first fix
    battery: BatteryRecord  # the pack's last report and its level, now (the record's may be a step older)
    gain_bound: dict  # the bound of K in force and the delay measured (``gain_bound.GainBound.snapshot``)


_new = tuple.__new__  # a record made positionally: by keyword, a 47-field named tuple costs several times as much


def make_record(ctx: StepContext, law_fields: tuple, truth: tuple | None, phase: int, armed: bool,
                failsafe: bool, controller: str, estimator: str, refs, flight, battery: BatteryRecord,
                gps: tuple | None = None, gps_count: int = 0) -> StepRecord:
    """The step's record from what the core's step left (``ctx``: its estimate, references, law output and
    rotor command), the law's fields (``AttitudeController.record_fields``: y_a, K and the bound of K in force
    now, after the reply), the truth (NED/FRD, or None), the operator's references (``refs``: ``roll``,
    ``pitch``, ``height_m`` or None), the flight state and the last GPS fix received (``(lat_deg, lon_deg,
    alt_m, vel_ned)`` or None) with the count of fixes. Made at every step, in the order of the fields."""
    est, law, e = ctx.est, ctx.law, ctx.est.ned
    pos, vel = e.pos_ned, e.vel_ned  # (no negative zero in telemetry: + 0.0)
    roll, pitch = est.roll, est.pitch
    ya_r, ya_p, k_r, k_p, bound_active, k_max = law_fields
    if truth is not None:
        tr, tp, _ = euler_ned_to_paper(truth[0], truth[1], truth[2])
        err = math.hypot(roll - tr, pitch - tp)
    else:
        tr = tp = err = None
    cref = ctx.ref
    return _new(StepRecord, (
        ctx.time_usec, ctx.t_s, phase, armed, failsafe, controller, estimator, roll, pitch, est.yaw, est.p, est.q,
        est.r, -pos[2] + 0.0, float(e.tilt_std), bool(e.aligned), (e.roll, e.pitch, e.yaw), (e.p, e.q, e.r),
        tuple(e.quaternion), tr, tp, err, refs.roll, refs.pitch, cref.ref_roll, cref.ref_pitch, refs.height_m,
        ya_r, ya_p, k_r, k_p, bound_active, k_max, law.v_roll, law.v_pitch, law.v_z, ctx.cmd,
        ctx.compute_s * 1e6, flight.landed_state, flight.mode, battery,
        (float(pos[0]) + 0.0, float(pos[1]) + 0.0, float(pos[2]) + 0.0),
        (float(vel[0]) + 0.0, float(vel[1]) + 0.0, float(vel[2]) + 0.0),
        flight.home, gps, gps_count, ch.TILTS_HELD_RAD))
