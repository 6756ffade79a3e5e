"""The core's rooms, each alone: the per-step record and the flight-log row made from it, the commander's
arming rules, the outer loops as pure laws, the failsafe action."""

from __future__ import annotations

import math

import pytest

from autopilot.commander import arming as commander
from autopilot.commander.arming import AUTO_ARM_EVERY
from autopilot.commander.battery import UNKNOWN, BatteryRecord
from autopilot.commander.commands import CommandError
from autopilot.commander.failsafe import CLEAR_AFTER_S, Failsafe, FailsafeSettings
from autopilot.control.holds import V_Z_MAX, HeightHold, VelocityHold
from autopilot.flightlog import COLUMNS, row_values
from autopilot.record import StepRecord
from protocols import channels as ch
from protocols.kinds import BatteryLevel

pytestmark = pytest.mark.unit

# the column of the flight log each record field is written to (None: written as NaN)
COLUMN_OF = {"t_s": "t_s", "time_usec": "time_usec", "phase": "phase", "roll": "est_roll_rad",
             "pitch": "est_pitch_rad", "yaw": "est_yaw_rad", "p": "est_p_rad_s", "q": "est_q_rad_s",
             "truth_roll": "truth_roll_rad", "truth_pitch": "truth_pitch_rad", "est_err": "est_err_rad",
             "ctl_ref_roll": "ref_roll_rad", "ctl_ref_pitch": "ref_pitch_rad", "y_a_roll": "ya_roll",
             "y_a_pitch": "ya_pitch", "k_roll": "k_roll", "k_pitch": "k_pitch", "v_roll": "v_roll",
             "v_pitch": "v_pitch", "v_z": "v_z", "compute_us": "compute_us", "height_m": "height_m",
             "ref_height_m": "ref_height_m", "landed_state": "landed_state"}
# the columns of the battery's fields (the record's ``battery``, a BatteryRecord)
BATTERY_COLUMN_OF = {"battery_v": "battery_v", "battery_a": "battery_a", "battery_remaining": "battery_remaining"}


def record(**over) -> StepRecord:
    base = {f: float(i + 1) for i, f in enumerate(StepRecord._fields)}
    base.update(armed=True, failsafe=False, controller="pid", estimator="imu", aligned=True, k_bound_active=True,
                attitude_ned=(0.1, 0.2, 0.3), rates_frd=(0.0, 0.0, 0.0), quaternion_ned=(1.0, 0.0, 0.0, 0.0),
                cmd=(5.0, 6.0, 7.0), ref_height_m=2.5, landed_state=2, flight_mode="land",
                battery=BatteryRecord(44.1, 25.2, 1.5, 66.0, 0.42, BatteryLevel.LOW))
    base.update(over)
    return StepRecord(**base)


def test_the_log_row_takes_each_field_to_its_column():
    rec = record()
    row = row_values(rec)
    assert len(row) == len(COLUMNS)
    idx = {c: i for i, c in enumerate(COLUMNS)}
    for field, col in COLUMN_OF.items():
        assert row[idx[col]] == getattr(rec, field), (field, col)
    assert row[idx["armed"]] == 1.0 and row[idx["failsafe"]] == 0.0 and row[idx["controller"]] == 1.0
    assert row[idx["k_bound_active"]] == 1.0
    assert [row[idx[f"cmd{i}_rad_s"]] for i in range(3)] == [5.0, 6.0, 7.0]
    assert row[idx["flight_mode"]] == 2.0  # FlightMode's order: hold, takeoff, land, idle
    for field, col in BATTERY_COLUMN_OF.items():
        assert row[idx[col]] == getattr(rec.battery, field), (field, col)
    assert row[idx["battery_level"]] == 2.0  # BatteryLevel's order: unknown, ok, low, critical, empty
    assert not any(math.isnan(x) for x in row)  # every column written


def test_what_does_not_apply_is_nan_in_the_log():
    row = row_values(record(k_roll=None, k_pitch=None, y_a_roll=None, y_a_pitch=None, truth_roll=None,
                         truth_pitch=None, est_err=None, ref_height_m=None, battery=UNKNOWN))
    idx = {c: i for i, c in enumerate(COLUMNS)}
    for col in ("k_roll", "k_pitch", "ya_roll", "ya_pitch", "truth_roll_rad", "truth_pitch_rad", "est_err_rad",
                "ref_height_m", "battery_v", "battery_a", "battery_remaining"):
        assert math.isnan(row[idx[col]]), col
    assert row[idx["battery_level"]] == 0.0  # unknown: no report yet


def test_no_time_before_release_in_the_log():
    row = row_values(record(t_s=-1.0))  # the record's time before release
    assert math.isnan(row[COLUMNS.index("t_s")])  # null in the sealed segments
    row = row_values(record(t_s=0.0))
    assert row[COLUMNS.index("t_s")] == 0.0


def test_the_record_is_frozen():
    rec = record()
    with pytest.raises(AttributeError):
        rec.roll = 0.0


class Checks:
    def __init__(self) -> None:
        self.reason: str | None = None

    def __call__(self) -> str | None:
        return self.reason


class Commander(commander.Commander):
    """The commander as the core drives it: the pre-arm checks handed in when it arms."""

    def __init__(self, rule: str, checks: Checks, say) -> None:
        super().__init__(rule, say)
        self.checks = checks

    def arm_command(self) -> bool:
        return super().arm_command(self.checks())

    def on_sample(self, t_s: float, sensor_count: int, auto_arm: bool) -> bool:
        why = super().on_sample(sensor_count, auto_arm)
        return why is not None and self.try_arm(why, t_s, self.checks())


@pytest.mark.parametrize("rule, auto, arms_at_release", [("release", False, True), ("manual", False, False),
                                                         ("manual", True, True), ("auto", True, True)])
def test_arming_at_release_follows_the_rule(rule, auto, arms_at_release):
    c = Commander(rule, Checks(), say=lambda s: None)
    assert c.on_phase(ch.PHASE_HOLD, auto) == ch.PHASE_WAITING
    assert c.on_phase(ch.PHASE_HOLD, auto) is None  # no change
    c.on_phase(ch.PHASE_FLIGHT, auto)
    assert c.on_sample(0.0, 1, auto) is arms_at_release and c.armed is arms_at_release


def test_a_failing_check_refuses_and_is_said_once_per_reason():
    said: list[str] = []
    checks = Checks()
    checks.reason = "estimator: no GPS fix yet"
    c = Commander("auto", checks, say=said.append)
    for n in range(1, 5 * AUTO_ARM_EVERY + 1):
        c.on_sample(-1.0, n, True)
    assert not c.armed and c.arm_refusal == checks.reason and len(said) == 1
    with pytest.raises(CommandError, match="arming refused: estimator: no GPS fix yet"):
        c.arm_command()
    checks.reason = None
    assert c.on_sample(-1.0, 6 * AUTO_ARM_EVERY, True) is True and c.armed and c.arm_refusal is None


def test_an_operator_disarm_holds_until_the_next_arm():
    c = Commander("auto", Checks(), say=lambda s: None)
    assert c.arm_command() is True and c.arm_command() is False  # already armed
    c.disarm_command()
    assert not c.on_sample(0.0, AUTO_ARM_EVERY, True) and not c.armed
    c.on_phase(ch.PHASE_FLIGHT, True)
    assert not c.on_sample(0.0, 1, True) and not c.armed
    assert c.arm_command() and c.armed


def test_a_new_session_disarms_unless_auto_arming():
    for auto in (False, True):
        c = Commander("release", Checks(), say=lambda s: None)
        c.on_phase(ch.PHASE_FLIGHT, auto)
        c.on_sample(0.0, 1, auto)
        c.on_phase(ch.PHASE_HOLD, auto)
        assert c.armed is auto


def test_height_hold_is_the_limited_pd_over_the_loop_gain():
    h = HeightHold(1.0, 2.0, 5.4249)
    assert h.update(1e-3, 10.0, 9.5, 0.1) == pytest.approx((1.0 * 0.5 - 2.0 * 0.1) / 5.4249)
    assert h.update(1e-3, 100.0, 0.0, 0.0) == pytest.approx(V_Z_MAX / 5.4249)  # limited
    assert h.update(1e-3, -100.0, 0.0, 0.0) == pytest.approx(-V_Z_MAX / 5.4249)


def test_velocity_hold_tilts_against_the_velocity_in_the_heading_frame():
    v = VelocityHold(0.1, 0.3)
    roll, pitch = v.update(1e-3, 0.0, 0.0, 0.0, 1.0, 0.0)  # flying forward (x): pitch back
    assert pitch == pytest.approx(-0.1) and roll == pytest.approx(0.0)
    roll, pitch = v.update(1e-3, 0.0, 0.0, math.pi / 2, 1.0, 0.0)  # heading +y: x is to the right
    assert roll == pytest.approx(-0.1, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)
    roll, pitch = v.update(1e-3, 0.0, 0.0, 0.0, 0.0, 100.0)
    assert roll == 0.3  # limited


def test_failsafe_actions():
    trim, last, law = (5.4, 5.4, 5.4), (6.0, 5.0, 4.0), (7.0, 7.0, 7.0)
    settings = FailsafeSettings(0.1, "zero", True, 1.0, True, 8.0, descent_scale=0.9)
    fs = Failsafe()
    assert fs.output(settings, law, trim, last) == (0.0, 0.0, 0.0)
    assert fs.output(settings._replace(action="trim"), law, trim, last) == trim
    assert fs.output(settings._replace(action="hold"), law, trim, last) == last
    assert fs.output(settings._replace(action="land"), law, trim, last) == law  # the law lands the vehicle
    fs.check_sensors(True, 0.0, 0.2)  # ... but nothing flies without the IMU: a blind descent
    assert fs.output(settings._replace(action="land"), law, trim, last) == pytest.approx((4.86,) * 3)
    fs.check_sensors(False, 0.0, 0.0)
    assert "entered" in fs.check_attitude(1.0, 1.2, 0.0, 1.0) and fs.active["attitude"]
    assert fs.check_attitude(1.1, 1.3, 0.0, 1.0) is None and fs.trips == 2  # the sensor timeout, then this
    assert fs.check_attitude(1.2, 0.1, 0.0, 1.0) is None  # clear, but not for CLEAR_AFTER_S yet
    assert fs.check_attitude(1.9, 1.3, 0.0, 1.0) is None and fs.trips == 2  # beyond again: still the one trip
    assert fs.check_attitude(2.0, 0.1, 0.0, 1.0) is None and fs.active["attitude"]
    assert "cleared at t=3.000" in fs.check_attitude(2.0 + CLEAR_AFTER_S, 0.1, 0.0, 1.0)


def test_make_record_puts_each_value_in_its_named_field():
    """The record is made positionally (for speed): each value must land in the field of its name."""
    from types import SimpleNamespace

    from autopilot.estimator.ekf import Estimate
    from autopilot.messages import LawOutput, PaperEstimate, References, StepContext
    from autopilot.record import make_record

    ned = Estimate(0.11, 0.12, 0.13, (0.9, 0.1, 0.2, 0.3), 0.21, 0.22, 0.23, (1.1, 1.2, -0.0), (0.0, 0.0, 0.0),
                   0.05, True, 0.0, (3.1, 3.2, -4.0), 7.0)
    est = PaperEstimate(0.31, 0.32, 0.33, 0.41, 0.42, 0.43, (1.0, 2.0, 3.0), 4.0, True, ned)
    ctx = StepContext(123456, 7.5, est, References(0.51, 0.52, 0.6, None), LawOutput(0.71, 0.72, 0.73, "flown"),
                      (101.0, 102.0, 103.0), 4.5e-5)
    refs = SimpleNamespace(roll=0.81, pitch=0.82, height_m=9.0)
    flight = SimpleNamespace(landed_state=2, mode="hold", home=(47.0, 8.0, 400.0))
    battery = BatteryRecord(44.1, 25.2, 1.5, 66.0, 0.42, BatteryLevel.LOW)
    rec = make_record(ctx, (0.91, 0.92, 1.1, 1.2, True, 12.5), (0.01, 0.02, 0.03), ch.PHASE_FLIGHT, True, False,
                      "sac", "imu", refs, flight, battery, (47.0, 8.0, 401.0, (0.0, 0.0, 0.0)), 3)
    want = {"time_usec": 123456, "t_s": 7.5, "phase": ch.PHASE_FLIGHT, "armed": True, "failsafe": False,
            "controller": "sac", "estimator": "imu", "roll": 0.31, "pitch": 0.32, "yaw": 0.33, "p": 0.41,
            "q": 0.42, "r": 0.43, "height_m": 4.0, "tilt_std": 0.05, "aligned": True,
            "attitude_ned": (0.11, 0.12, 0.13), "rates_frd": (0.21, 0.22, 0.23),
            "quaternion_ned": (0.9, 0.1, 0.2, 0.3), "ref_roll": 0.81, "ref_pitch": 0.82, "ctl_ref_roll": 0.51,
            "ctl_ref_pitch": 0.52, "ref_height_m": 9.0, "y_a_roll": 0.91, "y_a_pitch": 0.92, "k_roll": 1.1,
            "k_pitch": 1.2, "k_bound_active": True, "k_bound": 12.5, "v_roll": 0.71, "v_pitch": 0.72,
            "v_z": 0.73, "cmd": (101.0, 102.0, 103.0), "landed_state": 2, "flight_mode": "hold",
            "battery": battery, "pos_ned": (3.1, 3.2, -4.0), "vel_ned": (1.1, 1.2, 0.0),
            "home": (47.0, 8.0, 400.0), "gps": (47.0, 8.0, 401.0, (0.0, 0.0, 0.0)), "gps_count": 3,
            "tilt_cmd": ch.TILTS_HELD_RAD}
    assert set(want) | {"compute_us", "truth_roll", "truth_pitch", "est_err"} == set(StepRecord._fields)
    for name, value in want.items():
        assert getattr(rec, name) == value, name
    assert math.copysign(1.0, rec.vel_ned[2]) == 1.0  # no negative zero
    assert rec.compute_us == pytest.approx(45.0)
    assert rec.truth_roll is not None and rec.est_err == pytest.approx(
        math.hypot(0.31 - rec.truth_roll, 0.32 - rec.truth_pitch))
