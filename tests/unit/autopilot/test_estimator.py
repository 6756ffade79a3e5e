"""Attitude EKF against a thrust-only truth (no drag): alignment, tilted flight, long hover, paper tumble."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimator import AttitudeEkf, Estimate, TruthEstimator, make_estimator
from tests.unit.autopilot._trajectories import (
    Flight,
    G,
    Run,
    quat_dcm,
    rotation_error,
    run_filter,
    simulate,
    smoothstep,
    tilt_error,
)

pytestmark = pytest.mark.unit

RATE_HZ = 1000.0
HOLD_S = 5.0
START = (0.2, 0.1, 0.3)  # roll, pitch, yaw (rad, FRD / NED) during the hold


def _time(total_s: float) -> np.ndarray:
    return np.arange(int(round(total_s * RATE_HZ))) / RATE_HZ


def _errors(flight: Flight, run: Run) -> tuple[np.ndarray, np.ndarray]:
    """Full rotation error and tilt error (rad) at the recorded samples."""
    R_true = flight.dcm[run.idx]
    R_est = quat_dcm(run.quat)
    return rotation_error(R_true, R_est), tilt_error(R_true, R_est)


def _first_aligned(run: Run) -> int:
    assert run.aligned.any(), "never aligned"
    return int(np.argmax(run.aligned))


def _hold_only(seed: int) -> Flight:
    t = _time(HOLD_S)
    e = np.tile(START, (t.size, 1))
    return simulate(e, np.ones(t.size, bool), np.random.default_rng(seed))


def _tilted_flight(seed: int, fly_s: float = 60.0, kinematics: str = "rigid") -> Flight:
    """Hold, then 60 s at roll 0.2 rad: pitch eases to 0, a slow heading change; thrust = m g / cos(tilt)."""
    t = _time(HOLD_S + fly_s)
    e = np.empty((t.size, 3))
    e[:, 0] = START[0]
    e[:, 1] = START[1] * (1.0 - smoothstep((t - HOLD_S) / 2.0))
    e[:, 2] = START[2] + 0.5 * smoothstep((t - HOLD_S - 5.0) / 30.0)
    return simulate(e, t < HOLD_S, np.random.default_rng(seed), kinematics=kinematics)


def test_alignment_during_hold():
    flight = _hold_only(seed=11)
    ekf = AttitudeEkf()
    assert not ekf.aligned and ekf.alignment_report()
    run = run_filter(ekf, flight)
    i = _first_aligned(run)
    assert run.idx[i] / RATE_HZ < 3.0, f"aligned only at {run.idx[i] / RATE_HZ:.2f} s"
    assert ekf.aligned and ekf.alignment_report() == ""
    _, tilt = _errors(flight, run)
    assert tilt[i:].max() < 0.005, f"tilt error {tilt[i:].max():.5f} rad after alignment"
    bias_err = np.abs(run.gyro_bias[-1] - flight.gyro_bias[-1])
    assert bias_err.max() < 1e-3, f"gyro bias error {bias_err} rad/s"
    assert np.abs(flight.gyro_bias[-1]).min() > 4e-3  # the bias was really there to be found
    est = ekf.estimate()
    assert est.tilt_std < 0.005 and est.aligned
    assert abs(est.roll - START[0]) < 0.005 and abs(est.pitch - START[1]) < 0.005
    assert abs(est.yaw - START[2]) < 0.03


def test_alignment_report_names_what_is_missing():
    ekf = AttitudeEkf()
    ekf.set_held(True)
    for k in range(300):  # 0.3 s, no magnetometer
        ekf.update_imu(k / RATE_HZ, (0.0, 0.0, 0.0), (0.0, 0.0, -G))
    report = ekf.alignment_report()
    assert not ekf.aligned
    assert "magnetometer" in report and "data" in report


def test_tilted_accelerating_flight_needs_and_gets_gps_aiding():
    flight = _tilted_flight(seed=12)
    run = run_filter(AttitudeEkf(), flight)
    i = _first_aligned(run)
    rot, _ = _errors(flight, run)
    assert rot[i:].max() < 0.01, f"attitude error {rot[i:].max():.5f} rad"
    # the scenario is one where the accelerometer alone is wrong about the tilt
    fly = ~flight.held
    naive_roll = np.arctan2(-flight.accel[fly, 1], -flight.accel[fly, 2])
    naive_err = np.abs(naive_roll - flight.euler[fly, 0])
    assert np.median(naive_err) > 0.1, f"accel-as-gravity roll error only {np.median(naive_err):.3f} rad"
    lateral_acc = np.hypot(*np.gradient(flight.vel[fly, :2], 1.0 / RATE_HZ, axis=0).T)
    assert lateral_acc.min() > 1.5  # m/s^2: about g tan(0.2), sideways for the whole minute


@pytest.mark.slow
def test_ten_minute_hover_with_bias_random_walk():
    rng = np.random.default_rng(13)
    fly_s = 600.0
    t = _time(HOLD_S + fly_s)
    ease = 1.0 - smoothstep((t - HOLD_S) / 2.0)
    e = np.outer(ease, START)
    e[:, 2] = START[2]
    for axis, amp in ((0, 0.03), (1, 0.03), (2, 0.1)):
        for _ in range(3):
            f_hz, ph = rng.uniform(0.02, 0.5), rng.uniform(0.0, 2.0 * math.pi)
            e[:, axis] += amp / 3.0 * (1.0 - ease) * (np.sin(2 * math.pi * f_hz * t + ph) - math.sin(ph))
    flight = simulate(e, t < HOLD_S, rng)
    drift = np.abs(flight.gyro_bias[-1] - flight.gyro_bias[0]).max()
    run = run_filter(AttitudeEkf(), flight, every=20)
    i = _first_aligned(run)
    rot, _ = _errors(flight, run)
    assert rot[i:].max() < 0.01, f"attitude error {rot[i:].max():.5f} rad"
    assert np.abs(run.gyro_bias[-1] - flight.gyro_bias[-1]).max() < 1e-3
    assert drift > 2e-4  # the random walk moved the bias


def test_paper_kinematics_tumble_tracks_unwrapped_roll():
    t = _time(HOLD_S + 25.0)
    e = np.tile(START, (t.size, 1))
    up = smoothstep((t - HOLD_S - 1.0) / 2.0)
    down = smoothstep((t - HOLD_S - 4.0) / 2.0)
    e[:, 0] += 3.4 * (up - down)  # roll 0.2 -> 3.6 rad (past pi) -> 0.2
    e[:, 1] += 0.3 * np.sin(0.5 * np.clip(t - HOLD_S, 0.0, None))
    thrust = np.full(t.size, 4.5 * G)  # the vehicle falls and is flung sideways while upside down
    flight = simulate(e, t < HOLD_S, np.random.default_rng(14), kinematics="paper", thrust_n=thrust)
    assert flight.euler[:, 0].max() > 3.5
    run = run_filter(AttitudeEkf(kinematics="paper"), flight)
    i = _first_aligned(run)
    err = np.abs(run.euler - flight.euler[run.idx])
    assert err[i:, 0].max() < 0.02, f"roll error {err[i:, 0].max():.5f} rad"
    assert err[i:].max() < 0.02, f"Euler angle errors {err[i:].max(axis=0)} rad"
    assert run.euler[:, 0].max() > 3.5  # the output is unwrapped


@pytest.mark.parametrize("kinematics", ["rigid", "paper"])
def test_violent_tumble_while_falling_stays_consistent(kinematics):
    """Rates up to ~7.5 rad/s, pitch through +-90 deg, falling past 250 m/s: accurate and no false alarms."""
    t = _time(HOLD_S + 30.0)
    e = np.tile(START, (t.size, 1))
    ramp = smoothstep((t - HOLD_S) / 3.0)
    for axis, amp, f_hz in ((0, 4.0, 0.3), (1, 2.5, 0.2), (2, 1.0, 0.1)):
        e[:, axis] += amp * ramp * np.sin(2 * math.pi * f_hz * (t - HOLD_S))
    flight = simulate(e, t < HOLD_S, np.random.default_rng(18), kinematics=kinematics,
                      thrust_n=np.full(t.size, 4.5 * G))
    assert np.abs(flight.rates).max() > 7.0 and np.abs(flight.vel[:, 2]).max() > 250.0
    run = run_filter(AttitudeEkf(kinematics=kinematics), flight)
    i = _first_aligned(run)
    rot, _ = _errors(flight, run)
    assert rot[i:].max() < 0.01, f"attitude error {rot[i:].max():.5f} rad"
    if kinematics == "paper":
        err = np.abs(run.euler - flight.euler[run.idx])
        assert err[i:].max() < 0.01, f"Euler angle errors {err[i:].max(axis=0)} rad"
    p99 = np.percentile(run.innovation[i:], 99)
    assert p99 < 5.0, f"innovation p99 {p99:.2f} sigma: a failsafe would trip on a healthy estimate"


def test_paper_and_rigid_differ_on_the_same_gyro():
    """A sanity check that the two kinematic modes are really different integrations."""
    t = _time(3.0)
    e = np.zeros((t.size, 3))
    e[:, 0] = 0.5 * t
    e[:, 1] = 0.5 * t
    tumble = simulate(e, np.zeros(t.size, bool), np.random.default_rng(0), kinematics="paper",
                      gyro_noise=1e-9, turn_on_bias=(0.0, 0.0, 0.0))
    outs = {}
    for kin in ("rigid", "paper"):
        ekf = AttitudeEkf(kinematics=kin)
        for k in range(t.size):
            ekf.update_imu(t[k], tuple(tumble.gyro[k]), (0.0, 0.0, -G))
        outs[kin] = ekf.estimate()
    d = abs(outs["rigid"].yaw - outs["paper"].yaw)
    assert d > 0.05


def test_innovation_check_rises_on_inconsistent_gps_velocity():
    flight = _tilted_flight(seed=16, fly_s=30.0)
    offset = np.zeros_like(flight.gps_vel)
    t_gps = flight.gps_idx / RATE_HZ
    glitch = (t_gps >= 20.0) & (t_gps < 21.0)
    offset[glitch, 0] = 3.0  # m/s north, for one second
    run = run_filter(AttitudeEkf(), flight, gps_vel_offset=offset)
    t_rec = run.idx / RATE_HZ
    before = (t_rec > 10.0) & (t_rec < 19.95)
    during = (t_rec > 20.05) & (t_rec < 20.95)
    after = t_rec > 23.0
    quiet = np.percentile(run.innovation[before], 99)
    assert quiet < 5.0, f"innovation {quiet:.2f} sigma with consistent GPS"
    assert run.innovation[during].min() > 10.0, f"innovation only {run.innovation[during].min():.2f} sigma"
    assert np.percentile(run.innovation[after], 99) < 5.0
    rot, _ = _errors(flight, run)
    worst = rot[t_rec > HOLD_S + 1.0].max()
    assert worst < 0.01, f"attitude error {worst:.5f} rad: the glitch was absorbed instead of gated out"


def test_without_gps_the_attitude_holds_and_the_fix_that_returns_resets_the_position():
    """docs/estimator.md, "Without GPS": 20 s without a fix while tilted and accelerating sideways. The
    attitude is the gyro's, with the bias it had; velocity and position are dead reckoning, flagged
    (``gps_ok``); the first fix back resets them instead of being compared, so nothing trips."""
    flight = _tilted_flight(seed=17, fly_s=45.0)
    t_gps = flight.gps_idx / RATE_HZ
    ekf = AttitudeEkf()
    run = run_filter(ekf, flight, gps_lost=(t_gps >= 15.0) & (t_gps < 35.0))
    t_rec = run.idx / RATE_HZ
    assert run.gps_ok[(t_rec > 10.0) & (t_rec < 15.0)].all()
    assert not run.gps_ok[(t_rec > 16.1) & (t_rec < 35.0)].any()  # flagged within gps_timeout_s (1 s)
    assert run.gps_ok[t_rec > 35.2].all() and ekf.gps_regained == 1
    rot, _ = _errors(flight, run)
    assert rot[(t_rec > 15.0) & (t_rec < 35.0)].max() < 0.02, "the attitude drifted without GPS"
    assert np.percentile(run.innovation[t_rec > 35.0], 99) < 5.0, "the returning fix was gated, not reset"
    est = ekf.estimate()
    k = flight.gps_idx[-1]
    assert np.abs(np.array(est.pos_ned) - flight.pos[-1]).max() < 2.0  # back on the fix, within its noise
    assert np.abs(np.array(est.vel_ned) - flight.vel[k]).max() < 0.5
    assert rot[t_rec > 40.0].max() < 0.01


def test_truth_estimator_and_factory():
    truth = make_estimator("truth")
    assert isinstance(truth, TruthEstimator)
    truth.update_truth(1.0, 0.2, -0.1, 4.0, 0.01, 0.02, 0.03)
    est = truth.estimate()
    assert isinstance(est, Estimate)
    assert est.aligned and est.tilt_std == 0.0
    assert (est.roll, est.pitch, est.yaw) == (0.2, -0.1, 4.0)  # passed through, not wrapped
    assert (est.p, est.q, est.r) == (0.01, 0.02, 0.03)
    w, x, y, z = est.quaternion
    assert abs(w * w + x * x + y * y + z * z - 1.0) < 1e-12
    ekf = make_estimator("ekf", kinematics="paper", cov_decimation=5)
    assert isinstance(ekf, AttitudeEkf) and ekf.kinematics == "paper"
    with pytest.raises(ValueError, match="accepted"):
        make_estimator("kalman")
    with pytest.raises(ValueError, match="kinematics"):
        AttitudeEkf(kinematics="euler")


def test_heading_from_a_late_magnetometer():
    """No field for the first second of the hold: not aligned, then the first field sets the heading."""
    flight = _hold_only(seed=17)
    ekf = AttitudeEkf()
    ekf.set_held(True)
    for k in range(flight.t_s.size):
        mag = tuple(flight.mag[k]) if k >= 1000 else None
        ekf.update_imu(float(flight.t_s[k]), tuple(flight.gyro[k]), tuple(flight.accel[k]), mag)
        if k == 999:
            assert not ekf.aligned and "magnetometer" in ekf.alignment_report()
    est = ekf.estimate()
    assert ekf.aligned
    assert abs(est.yaw - START[2]) < 0.03, f"yaw error {est.yaw - START[2]:.4f} rad"


@pytest.mark.parametrize("height_m", [1.2, 3.0, 20.0])
def test_the_barometer_starts_from_the_height_the_first_fix_gives(height_m):
    """Held at a height, with the barometer's samples arriving before the first GPS fix: the baro offset is
    taken against the height that fix gives, not against the zero before it. (It was taken from a mean of
    samples mostly from before the fix: a vehicle held at 1.2 m read 0.64 m, half-way between the two.)"""
    ekf = AttitudeEkf()
    ekf.set_held(True)
    baro = 400.0 + height_m
    for k in range(4000):
        t = k / RATE_HZ
        ekf.update_imu(t, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665), (0.2, 0.0, 0.4), baro)
        if k % 100 == 99:
            ekf.update_gps(t, (0.0, 0.0, -height_m), (0.0, 0.0, 0.0))
    assert -ekf.estimate().pos_ned[2] == pytest.approx(height_m, abs=0.02)
    assert ekf.innovation_ratios()["baro"] < 1.0
