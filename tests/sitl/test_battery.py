"""A small battery through the real processes (`vtav sitl --lockstep` at real-time pace): the pack the scenario
file gives drains at hover; the autopilot reports it over zenoh and MAVLink, warns at BAT_LOW_THR, and at
BAT_CRIT_THR lands by itself, disarms once down, and refuses to arm again. The pack is sized so that all of it
takes seconds: from 50 % to the low level (45 %) in under two seconds of flight, to the critical one (40 %) in
about three, with some thirteen seconds of hover left for a landing from 3 m (about six, touchdown and detection
included). The attitude and the height come from the simulator's truth: this is about the battery, and the
estimator's height would take longer to settle than the whole run."""

from __future__ import annotations

import time

import pytest
from pymavlink import mavutil

from tests.sitl.stack import Sitl

pytestmark = pytest.mark.sitl

INSTANCE = 28  # vtav sitl's instance for this module (its own simulator port, 4560 + 28)
M = mavutil.mavlink

SCENARIO = """
description = "a small battery: warned, landed and grounded by the battery failsafe"

[simulator]
kinematics = "quaternion"
start_altitude_m = 3.0
ground = true
hold_s = 1.0
duration_s = { sac = 0.0, pid = 0.0 }

[simulator.initial]
rotor_rad_s = [5.4249, 5.4249, 5.4249]

[simulator.battery]
capacity_ah = 0.22           # about 3 % of the charge a second at hover (24 A)
initial_charge = 0.5

[autopilot]
controller = "sac"
estimator = "truth"
arm = "auto"

[autopilot.params]
HGT_HOLD_EN = 1
VEL_HOLD_EN = 1
SAC_DEADZONE = 0.02
BAT_LOW_THR = 0.45
BAT_CRIT_THR = 0.4
"""


@pytest.fixture(scope="module")
def grounded(tmp_path_factory):
    """The run, up to the vehicle disarmed on the ground by the battery failsafe: (sitl, telemetry seen)."""
    d = tmp_path_factory.mktemp("battery")
    scenario = d / "small-battery.toml"
    scenario.write_text(SCENARIO)
    s = Sitl(d, INSTANCE, "--scenario", str(scenario), lockstep=True)
    try:
        s.wait("armed and flying", lambda st: st["armed"] and st["phase"] == "flight", 60)
        deadline = time.monotonic() + 5.0
        while (seen := s.telemetry(5))[0]["t_s"] < 0.5 and time.monotonic() < deadline:  # the pack under load
            time.sleep(0.1)
        s.wait("landing", lambda st: st["flight_mode"] == "land", 15)
        s.wait("landed and disarmed", lambda st: not st["armed"], 20)
        yield s, seen
    finally:
        s.stop()


def test_the_battery_is_in_the_zenoh_telemetry(grounded):
    sitl, seen = grounded
    for t in seen:
        assert 40.0 < t["battery_v"] <= 50.4, t  # 12 cells under a hover load
        assert 10.0 < t["battery_a"] < 40.0, t
        assert 0.4 <= t["battery_remaining"] <= 0.5 and t["battery_level"] in ("ok", "low", "critical"), t
    now = sitl.telemetry(2)[-1]
    assert now["battery_level"] == "critical" and now["battery_remaining"] <= 0.4
    assert now["battery_used_ah"] > 0.0 and now["battery_used_wh"] > 0.0


def test_the_critical_level_landed_the_vehicle_and_it_may_not_arm_again(grounded):
    sitl, _ = grounded
    st = sitl.status()
    assert st["landed_state"] == "on_ground" and st["flight_mode"] == "hold"  # disarmed: back to hold
    out = (sitl.log_dir / "autopilot.log").read_text(errors="replace")
    assert "battery low: 45 % remaining" in out
    assert "battery critical: 40 % remaining" in out and ": landing" in out
    assert " battery: land {} -> ok" in out  # through the one command path, with its source
    assert "disarmed: landed for COM_DISARM_LAND" in out
    assert "battery empty" not in (sitl.log_dir / "simulator.log").read_text(errors="replace")  # down in time
    r = sitl.gcs("arm")
    assert r.returncode == 1 and "battery: critical" in r.stderr, (r.stdout, r.stderr)


def test_the_ground_station_link_said_it_and_sent_it(grounded):
    sitl, _ = grounded
    time.sleep(1.2)  # gcs.tlog is flushed at least every second
    log = mavutil.mavlink_connection(str(sitl.log_dir / "gcs.tlog"))
    texts, battery, sys_status = [], [], []
    while (m := log.recv_match(type=["STATUSTEXT", "BATTERY_STATUS", "SYS_STATUS"])) is not None:
        if m.get_type() == "STATUSTEXT":
            texts.append((m.severity, m.text))
        elif m.get_type() == "BATTERY_STATUS":
            battery.append(m)
        else:
            sys_status.append(m)
    assert any(sev == M.MAV_SEVERITY_WARNING and t.startswith("battery low") for sev, t in texts), texts
    assert any(sev == M.MAV_SEVERITY_CRITICAL and t.startswith("battery critical") for sev, t in texts), texts
    states = [b.charge_state for b in battery]
    assert M.MAV_BATTERY_CHARGE_STATE_LOW in states and states[-1] == M.MAV_BATTERY_CHARGE_STATE_CRITICAL
    assert all(40000 < b.voltages[0] <= 50400 and b.voltages[1] == 65535 for b in battery)
    assert all(0 <= b.battery_remaining <= 50 for b in battery)
    reported = [s for s in sys_status if s.voltage_battery != 65535]
    assert reported and all(40000 < s.voltage_battery <= 50400 and 0 <= s.battery_remaining <= 50 for s in reported)
    assert not reported[-1].onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY  # critical
