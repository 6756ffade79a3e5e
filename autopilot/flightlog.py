"""The autopilot's flight log: every control step's inputs, estimate, setpoint, controller internals, outputs."""

from __future__ import annotations

from pathlib import Path

from autopilot.commander.land_detector import LandedState
from plumbing.logbudget import LogSettings
from protocols.channels import PHASE_NAMES
from protocols.columnlog import BOOL, ENUM, INT, ColumnLog, Field
from protocols.kinds import BatteryLevel, ControllerKind, FlightMode

COLUMNS = [
    "t_s", "time_usec", "phase", "armed", "failsafe", "controller",
    "est_roll_rad", "est_pitch_rad", "est_yaw_rad", "est_p_rad_s", "est_q_rad_s",
    "truth_roll_rad", "truth_pitch_rad", "est_err_rad",
    "ref_roll_rad", "ref_pitch_rad",
    "ya_roll", "ya_pitch", "k_roll", "k_pitch", "v_roll", "v_pitch", "v_z", "k_bound_active",
    "cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s", "compute_us",
    "height_m", "ref_height_m", "landed_state", "flight_mode",
    "battery_v", "battery_a", "battery_remaining", "battery_level", "k_bound",
]
#: The ``flight_mode`` column's codes: the position in protocols.kinds.FlightMode.
FLIGHT_MODE_CODES = {m: float(i) for i, m in enumerate(FlightMode)}
#: The ``battery_level`` column's codes: the position in protocols.kinds.BatteryLevel (0 = unknown).
BATTERY_LEVEL_CODES = {b: float(i) for i, b in enumerate(BatteryLevel)}
IDX = {c: i for i, c in enumerate(COLUMNS)}

_RAD, _RATE = Field(unit="rad"), Field(unit="rad/s")
#: What each column is, as the sealed segments store it (protocols/columnlog.py): the enumerations as
#: dictionaries of their labels (code i is label i), booleans, units and descriptions in the field metadata.
FIELDS: dict[str, Field] = {
    "t_s": Field(unit="s", description="time since release; null before it"),
    "time_usec": Field(INT, unit="us", description="the sample's time (HIL_SENSOR time_usec)"),
    "phase": Field(ENUM, labels=tuple(PHASE_NAMES[i] for i in range(len(PHASE_NAMES))),
                   description="the simulator's phase, as its HEARTBEAT said"),
    "armed": Field(BOOL),
    "failsafe": Field(BOOL, description="a failsafe monitor has tripped"),
    "controller": Field(ENUM, labels=tuple(k.value for k in ControllerKind),
                        description="the attitude law in force (CTL_TYPE)"),
    "est_roll_rad": Field(unit="rad", description="the estimate the laws used, paper's frame"),
    "est_pitch_rad": _RAD, "est_yaw_rad": _RAD, "est_p_rad_s": _RATE, "est_q_rad_s": _RATE,
    "truth_roll_rad": Field(unit="rad", description="the simulator's truth; null when it sends none"),
    "truth_pitch_rad": _RAD,
    "est_err_rad": Field(unit="rad", description="|estimate - truth| of roll and pitch"),
    "ref_roll_rad": Field(unit="rad", description="the reference the attitude law followed"),
    "ref_pitch_rad": _RAD,
    "ya_roll": Field(description="the SAC's augmented output y_a; null for the PID"), "ya_pitch": Field(),
    "k_roll": Field(description="the SAC's adaptive gain K; null for the PID"), "k_pitch": Field(),
    "v_roll": Field(unit="rad/s^2", description="the law's command v of the decoupled axis"),
    "v_pitch": Field(unit="rad/s^2"),
    "v_z": Field(description="the height hold's command of the decoupled vertical axis"),
    "k_bound_active": Field(BOOL, description="K is at its bound"),
    **{f"cmd{i}_rad_s": Field(unit="rad/s", description=f"rotor speed command, fan {i}") for i in range(3)},
    "compute_us": Field(unit="us", description="the step's compute time"),
    "height_m": Field(unit="m", description="height of the estimate above home"),
    "ref_height_m": Field(unit="m", description="the height hold's reference; null without one"),
    "landed_state": Field(ENUM, labels=tuple(s.name.lower() for s in LandedState),
                          description="the land detector's, as MAV_LANDED_STATE"),
    "flight_mode": Field(ENUM, labels=tuple(m.value for m in FlightMode)),
    "battery_v": Field(unit="V", description="as the last BATTERY_STATUS said; null before one"),
    "battery_a": Field(unit="A"),
    "battery_remaining": Field(description="fraction of the capacity, 0 .. 1"),
    "battery_level": Field(ENUM, labels=tuple(b.value for b in BatteryLevel), description="judged against BAT_*"),
    "k_bound": Field(description="the bound of K in force; null for the PID"),
}


#: The columns whose every change is kept in a thinned (``--log-rate-hz``) log: arming, the phase, failsafes,
#: the law, the flight mode, the land detector, the battery's level.
EVENT_COLUMNS = ("phase", "armed", "failsafe", "controller", "landed_state", "flight_mode", "battery_level")


def open_flight_log(log_dir: Path, settings: LogSettings | None = None, events=None, say=print) -> ColumnLog:
    """``autopilot.parquet/`` in the run folder (``protocols/columnlog.py``), with its segments of
    ``settings.segment_mb`` and, at ``settings.rate_hz``, thinned with every event row kept (a change of an
    :data:`EVENT_COLUMNS` value, or of what ``events()`` returns: the commands and the tripped monitors)."""
    settings = settings or LogSettings()
    return ColumnLog(log_dir / "autopilot", COLUMNS, segment_rows=settings.segment_bytes // (8 * len(COLUMNS)),
                     rate_hz=settings.rate_hz, event_columns=EVENT_COLUMNS, events=events,
                     keep_every_row=settings.keep_every_row, say=say, schema=FIELDS)


_NAN = float("nan")
#: The ``controller`` column's codes, by the record's name of the law (``ControllerKind.code``).
CONTROLLER_CODES = {k.value: float(k.code) for k in ControllerKind}


def _nan(v):
    return _NAN if v is None else v


def row_values(rec) -> tuple:
    """One row from a step's :class:`~autopilot.record.StepRecord` (None is written as NaN), in the order of
    :data:`COLUMNS` (tests/unit/autopilot/test_record.py checks it column by column): one tuple, which the
    column log copies into its ring in one assignment."""
    b = rec.battery  # as the last BATTERY_STATUS left it (the pack reports at 10 Hz)
    t_s, cmd = rec.t_s, rec.cmd
    return (
        t_s if t_s >= 0.0 else _NAN,  # the record's -1 before release: no time yet
        rec.time_usec, rec.phase, 1.0 if rec.armed else 0.0, 1.0 if rec.failsafe else 0.0,
        CONTROLLER_CODES[rec.controller], rec.roll, rec.pitch, rec.yaw, rec.p, rec.q,
        _nan(rec.truth_roll), _nan(rec.truth_pitch), _nan(rec.est_err), rec.ctl_ref_roll, rec.ctl_ref_pitch,
        _nan(rec.y_a_roll), _nan(rec.y_a_pitch), _nan(rec.k_roll), _nan(rec.k_pitch),
        rec.v_roll, rec.v_pitch, rec.v_z, 1.0 if rec.k_bound_active else 0.0, cmd[0], cmd[1], cmd[2],
        rec.compute_us, rec.height_m, _nan(rec.ref_height_m), float(rec.landed_state),
        FLIGHT_MODE_CODES[rec.flight_mode], _nan(b.battery_v), _nan(b.battery_a), _nan(b.battery_remaining),
        BATTERY_LEVEL_CODES[b.battery_level], _nan(rec.k_bound),
    )
