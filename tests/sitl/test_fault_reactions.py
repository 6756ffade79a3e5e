"""The vehicle's answers to faults, through the real processes in lockstep on the real estimator with its
monitors on (docs/parameters.md, "Failsafe actions"; docs/estimator.md, "Without GPS"):

- the `gps-loss` scenario flies through 20 s without GPS: the autopilot says when the GPS went and came
  back, no monitor trips, the attitude and the height hold;
- a GPS jump trips the estimator monitor and the vehicle lands (level, down) instead of falling; an IMU
  that drops out trips the sensor timeout after FS_SENS_TO of sensor time, the rotors go to the blind
  descent, and the monitor recovers when the IMU returns;
- the `sensor-faults` scenario's gyro bias step trips the estimator monitor without chatter, and the vehicle
  lands upright."""

from __future__ import annotations

import json
import re
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from autopilot.flightlog import FLIGHT_MODE_CODES
from autopilot.params import BY_NAME
from protocols.columnlog import read_log
from protocols.kinds import FlightMode
from vtav.runner.run import RunSpec, run

pytestmark = [pytest.mark.sitl]

ENTERED = re.compile(r"failsafe (\w+) entered at t=([-\d.]+) s")
CLEARED = re.compile(r"failsafe (\w+) cleared at t=([-\d.]+) s")
LAND = FLIGHT_MODE_CODES[FlightMode.LAND]


def _run(scenario: str, out: Path) -> tuple[str, dict]:
    run(RunSpec(scenario, "sac", None, None, None, 1, out, progress=False, figure=False, timeout_s=300))
    return (out / "autopilot.log").read_text(errors="replace"), json.loads((out / "autopilot.json").read_text())


def _times(pattern: re.Pattern, log: str, monitor: str) -> list[float]:
    return [float(t) for name, t in pattern.findall(log) if name == monitor]


def test_gps_loss_is_flown_through_on_the_barometer_and_the_gyro():
    out = Path(tempfile.mkdtemp(prefix="vtav-gps-loss-"))
    log, res = _run("gps-loss", out)
    lost = re.search(r"t=([\d.]+) s GPS lost", log)
    back = re.search(r"t=([\d.]+) s GPS back", log)
    assert lost and back, log[-2000:]
    assert 5.0 < float(lost.group(1)) <= 6.2  # the outage from 5 s, flagged after gps_timeout_s (1 s)
    assert 25.0 <= float(back.group(1)) < 25.3  # the first fix after 25 s
    assert res["failsafe_trips"] == 0, log[-2000:]
    sim = read_log(out / "simulator")
    flying = sim[sim["phase"] == 2]
    assert np.abs(flying[["roll_rad", "pitch_rad"]].to_numpy()).max() < 0.1
    height = flying["z_m"] - flying["z_m"].iloc[0]  # the simulator's frame: z up
    assert np.abs(height).max() < 0.5, "the height hold did not hold on the barometer"


def _faulty(d: Path) -> Path:
    path = d / "jump-and-dropout.toml"
    path.write_text("""description = "a GPS jump, then an IMU dropout"
[simulator]
kinematics = "quaternion"
sensor_rate_hz = 1000
physics_rate_hz = 1000
start_altitude_m = 1000.0
ground = false
hold_s = 3.0
duration_s = { sac = 6.0, pid = 6.0 }
[simulator.initial]
rotor_rad_s = [5.4249, 5.4249, 5.4249]
[[simulator.events]]
at_s = 1.0
until_s = 1.5
fault = "gps_jump"
north_m = 30.0
[[simulator.events]]
at_s = 4.0
until_s = 4.3
fault = "imu_dropout"
[autopilot]
controller = "sac"
estimator = "imu"
arm = "release"
failsafe = { attitude = true, estimator = true }
[autopilot.params]
CTL_TRIM0 = 5.4249
CTL_TRIM1 = 5.4249
CTL_TRIM2 = 5.4249
""")
    return path


def test_a_gps_jump_lands_the_vehicle_and_a_silent_imu_descends_blind_until_it_returns():
    d = Path(tempfile.mkdtemp(prefix="vtav-reactions-"))
    log, res = _run(str(_faulty(d)), d / "run")
    est = _times(ENTERED, log, "estimator")
    assert est and 1.0 < est[0] < 1.2, log[-3000:]  # the first fix after the jump
    assert "failsafe landing from" in log
    ap = read_log(d / "run" / "autopilot")
    after = ap[ap["t_s"] > est[0] + 0.01]
    assert (after["flight_mode"] == LAND).all() and after["armed"].all()  # landing, never cut
    timeout_s = BY_NAME["FS_SENS_TO"].default
    entered, cleared = _times(ENTERED, log, "sensor_timeout"), _times(CLEARED, log, "sensor_timeout")
    assert entered and entered[0] == pytest.approx(4.0 + timeout_s, abs=0.003), log[-3000:]  # sensor time
    assert cleared and cleared[0] == pytest.approx(4.3, abs=0.003)
    blind = ap[(ap["t_s"] > entered[0] + 0.002) & (ap["t_s"] < 4.29)]
    speeds = blind[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]].to_numpy()
    scale = np.sqrt(BY_NAME["FS_DESC_THR"].default)
    assert len(blind) > 100 and np.allclose(speeds, 5.4249 * scale, rtol=1e-3)  # the trim, at the descent
    sim = read_log(d / "run" / "simulator")
    flying = sim[sim["phase"] == 2]
    assert np.abs(flying[["roll_rad", "pitch_rad"]].to_numpy()).max() < 0.3  # level enough, throughout
    assert flying["vz_m_s"].iloc[-1] < -0.2  # z up: going down
    assert res["failsafe_trips"] >= 2


def test_a_gyro_bias_step_trips_the_estimator_monitor_once_and_the_vehicle_lands_upright():
    out = Path(tempfile.mkdtemp(prefix="vtav-sensor-faults-"))
    log, res = _run("sensor-faults", out)
    est = _times(ENTERED, log, "estimator")
    assert est and 3.0 < est[0] < 6.0, log[-3000:]  # within the bias window (3 s .. 6 s)
    assert len(est) <= 3, f"the monitor chattered: {est}"
    ap = read_log(out / "autopilot")
    assert (ap[ap["t_s"] > est[0] + 0.01]["flight_mode"] == LAND).all()
    sim = read_log(out / "simulator")
    flying = sim[sim["phase"] == 2]
    assert np.abs(flying[["roll_rad", "pitch_rad"]].to_numpy()).max() < 0.4


def test_small_sensor_faults_are_absorbed_by_the_estimator_without_a_failsafe():
    """docs/simulator.md, "The vehicle's answers": gyro noise, an accelerometer bias, a magnetic disturbance
    and a barometer drift within the estimator's gates are absorbed: no monitor trips, the vehicle stays
    level, on the real estimator."""
    d = Path(tempfile.mkdtemp(prefix="vtav-absorbed-"))
    events = [("gyro_noise", 1.0, 2.0, "scale = 3.0"), ("accel_bias", 2.0, 3.0, "x_m_s2 = 0.05"),
              ("mag_disturbance", 3.0, 4.0, "y_gauss = 0.02"), ("baro_drift", 4.0, 5.0, "rate_m_s = 0.2")]
    text = _faulty(d).read_text().split("[[simulator.events]]")[0]
    text += "".join(f'[[simulator.events]]\nat_s = {a}\nuntil_s = {u}\nfault = "{n}"\n{args}\n'
                    for n, a, u, args in events)
    tail = _faulty(d).read_text().split("[autopilot]", 1)[1]
    path = d / "absorbed.toml"
    path.write_text(text + "[autopilot]" + tail)
    log, res = _run(str(path), d / "run")
    assert res["failsafe_trips"] == 0, log[-3000:]
    sim = read_log(d / "run" / "simulator")
    flying = sim[sim["phase"] == 2]
    assert np.abs(flying[["roll_rad", "pitch_rad"]].to_numpy()).max() < 0.05


LOW_HOVER = Path(__file__).resolve().parents[2] / "vtav" / "scenarios" / "hover.toml"


def test_commands_lost_near_the_ground_a_hard_touchdown_is_followed_by_the_estimator_and_flown_out_of():
    """The hover at 1.2 m, its commands lost for 0.35 s with the thrust cut (as a host that holds the
    autopilot up would): the vehicle hits the ground at about 3 m/s. The accelerometer feels the impact, so
    the estimate stops with the vehicle: no monitor trips (before, the estimate went on falling through the
    ground, the estimator monitor tripped and the failsafe landing climbed the vehicle), and the height hold
    takes it back up to its height."""
    d = Path(tempfile.mkdtemp(prefix="vtav-touchdown-"))
    text = LOW_HOVER.read_text().replace("start_altitude_m = 10.0", "start_altitude_m = 1.2")
    text = text.replace("duration_s = { sac = 0.0, pid = 0.0 }", "duration_s = { sac = 10.0, pid = 10.0 }")
    text = text.replace("[simulator.initial]", '[[simulator.events]]\nat_s = 5.0\nuntil_s = 5.35\n'
                        'fault = "command_loss"\nzero = 1\n\n[simulator.initial]')
    path = d / "low-hover-command-loss.toml"
    path.write_text(text)
    log, res = _run(str(path), d / "run")
    sim = read_log(d / "run" / "simulator")
    flying = sim[sim["phase"] == 2]
    lost = flying[(flying["t_s"] >= 5.0) & (flying["t_s"] < 5.35)]
    assert (lost[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]].to_numpy() == 0.0).all()  # the thrust was cut
    assert flying["z_m"].min() < 0.01 and flying["vz_m_s"].min() < -2.5  # down on the ground, hard
    assert res["failsafe_trips"] == 0 and "failsafe" not in log, log[-3000:]
    ap = read_log(d / "run" / "autopilot")
    merged = ap.merge(flying, on="t_s", suffixes=("", "_sim"))
    after = merged[merged["t_s"] > 5.3]
    assert len(after) > 1000
    assert (after["height_m"] - after["z_m"]).abs().max() < 1.0  # the estimate stopped with the vehicle ...
    assert abs(flying["z_m"].iloc[-1] - flying[flying["t_s"] < 5.0]["z_m"].iloc[-1]) < 0.2  # ... back up


def _delayed_hover(d: Path, monitor: int) -> Path:
    """The hover with 12 ms of command delay and the adaptive gain bounded at 160 (the real-time bound, set
    for two samples of delay): a loop slower than its bound was set for."""
    text = LOW_HOVER.read_text().replace("duration_s = { sac = 0.0, pid = 0.0 }",
                                         "duration_s = { sac = 8.0, pid = 8.0 }")
    text = text.replace("[simulator.initial]", "[simulator.actuators]\ndelay_steps = 12\n\n[simulator.initial]")
    text = text.replace("FS_SAT_EN = 1", f"FS_SAT_EN = {monitor}\nSAC_K_MAX = 160")
    path = d / f"delayed-hover-{monitor}.toml"
    path.write_text(text)
    return path


def test_a_law_in_a_limit_cycle_lowers_its_gain_bound_and_lands_instead_of_climbing_away():
    """With the monitor off, the adaptive gain runs to its bound, the rotors chatter between their limits at
    a small tilt and the vehicle climbs away (140 m in 8 s); with it on (the interactive scenarios' setting)
    the bound halves until the chatter ends (K clipped to it, the rest of the law's state kept), and the
    vehicle lands from about its height."""
    d = Path(tempfile.mkdtemp(prefix="vtav-limit-cycle-"))
    with ThreadPoolExecutor(2) as pool:
        (off_log, _), (on_log, on_res) = pool.map(lambda m: _run(str(_delayed_hover(d, m)), d / f"fs{m}"), (0, 1))
    off = read_log(d / "fs0" / "simulator")
    assert off["z_m"].iloc[-1] > 50.0 and "limit cycle" not in off_log  # the failure the monitor is for
    on = read_log(d / "fs1" / "simulator")
    on = on[on["phase"] == 2]
    halvings = re.findall(r"limit cycle: the adaptive gain's bound halved, ([\d.]+) -> ([\d.]+)", on_log)
    assert halvings and halvings[0] == ("160", "80"), on_log[-3000:]
    assert "failsafe saturation entered" in on_log and "landing from" in on_log
    assert on["z_m"].max() < 15.0 and on["z_m"].iloc[-1] < on["z_m"].max() - 3.0  # held near, then coming down
    late = on[on["t_s"] > 3.0]
    assert late["saturated"].mean() < 0.05  # the chatter has ended
    ap = read_log(d / "fs1" / "autopilot")
    assert (ap[ap["t_s"] > 1.0]["flight_mode"] == LAND).all() and on_res["failsafe_trips"] >= 1
