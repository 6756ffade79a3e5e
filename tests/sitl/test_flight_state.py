"""Flight state through the real processes (`vtav sitl --lockstep` at real-time pace, zenoh and the MAVLink GCS
link): a plain disarm in the air is refused and the vehicle keeps its height, a forced one disarms; `land`
brings the hover vehicle down and it disarms by itself; from `ground-start`, arm, take off, land, over zenoh and
MAVLink."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from tests.sitl.mavlink_gcs import command_resent, connect, joined_text, texts, wait_text
from tests.sitl.stack import Sitl

pytestmark = pytest.mark.sitl

M = mavutil.mavlink


def heights(sitl: Sitl, n: int = 10) -> list[float]:
    return [t["height_m"] for t in sitl.telemetry(n)]


def settles(sitl: Sitl, lo: float, hi: float, timeout: float = 10.0) -> list[float]:
    """The heights once ``n`` telemetry samples in a row are all within (lo, hi): a take-off overshoots a
    little before it holds; fail with the last ones seen when it does not settle within ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        h = heights(sitl)
        if all(lo < x < hi for x in h):
            return h
        assert time.monotonic() < deadline, f"the height did not settle in ({lo}, {hi}) within {timeout} s: {h}"
        time.sleep(0.5)


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("flight-hover"), 25, lockstep=True)
    try:
        s.wait("armed and flying", lambda st: st["armed"] and st["phase"] == "flight", 60)
        yield s
    finally:
        s.stop()


def test_hover_reads_its_height_above_the_ground_and_in_the_air(hover):
    st = hover.status()
    assert st["landed_state"] == "in_air" and st["flight_mode"] == "hold"
    assert st["home"] is not None
    h = heights(hover)
    assert all(9.0 < x < 11.0 for x in h), h  # held at 10 m above a ground at 0, read as 10 m


def test_a_plain_disarm_in_flight_is_refused_on_both_links_and_the_vehicle_keeps_its_height(hover):
    r = hover.gcs("disarm")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "refused: in flight; land first (vtav gcs land) or --force" in r.stderr
    c = connect(f"udpin:127.0.0.1:{hover.gcs_port}", wait_s=10)
    try:
        ack = command_resent(c, hover.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        assert wait_text(c, "in flight; land first") is not None
    finally:
        c.close()
    time.sleep(1.0)
    st = hover.status()
    assert st["armed"] is True and st["landed_state"] == "in_air"
    assert all(9.0 < x < 11.0 for x in heights(hover)), "the vehicle did not keep its height"


def test_a_height_below_the_ground_or_above_the_ceiling_is_refused_on_both_links_with_the_reason(hover):
    ref = hover.telemetry(1)[0]["ref_height_m"]
    r = hover.gcs("setpoint", "--height-m", "-5")
    assert r.returncode == 1, (r.stdout, r.stderr)  # refused by the vehicle, as the CLI says refusals
    assert "refused: setpoint height_m = -5 m refused: at or below the ground under home" in r.stderr, r.stderr
    home_alt = hover.status()["home"][2]
    c = connect(f"udpin:127.0.0.1:{hover.gcs_port}", wait_s=10)
    try:  # a takeoff (its altitude above mean sea level) beyond the ceiling, over MAVLink: DENIED, and why
        ack = command_resent(c, hover.system, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, home_alt + 500.0)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        assert joined_text(c, "refused: above the ceiling NAV_HGT_MAX = 120 m"), texts(c)
    finally:
        c.close()
    st = hover.status()
    assert st["armed"] is True and st["landed_state"] == "in_air" and st["flight_mode"] == "hold", st
    tel = hover.telemetry(5)
    assert all(t["ref_height_m"] == ref for t in tel), tel  # nothing changed
    assert all(9.0 < t["height_m"] < 11.0 for t in tel), [t["height_m"] for t in tel]


def test_land_brings_the_hover_vehicle_down_and_it_disarms_by_itself(hover):
    r = hover.gcs("land")
    assert r.returncode == 0 and "flight mode land" in r.stdout, (r.stdout, r.stderr)
    hover.wait("landing", lambda st: st["flight_mode"] == "land", 5)
    # 10 m at NAV_LAND_SPEED 0.7 m/s, touchdown, then COM_DISARM_LAND 2 s
    st = hover.wait("landed and disarmed", lambda st: not st["armed"], 45)
    assert st["landed_state"] == "on_ground"
    h = heights(hover, 5)
    assert all(abs(x) < 1.5 for x in h), h  # the estimate on GPS and baro: within about a metre
    out = hover.output()
    assert "landed: rotors at idle" in out and "disarmed: landed for COM_DISARM_LAND" in out


@pytest.fixture(scope="module")
def ground(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("flight-ground"), 26, "--scenario", "ground-start", lockstep=True)
    try:
        s.wait("released on the ground", lambda st: st["phase"] == "flight" and st["aligned"], 60)
        yield s
    finally:
        s.stop()


def test_ground_start_takeoff_then_land_over_zenoh(ground):
    st = ground.status()
    assert st["armed"] is False and st["landed_state"] == "on_ground"
    assert ground.gcs("takeoff", "--height-m", "3").returncode == 1  # not armed
    r = ground.gcs("arm")
    assert r.returncode == 0, r.stderr
    st = ground.wait("idle on the ground", lambda st: st["flight_mode"] == "idle", 5)
    assert st["landed_state"] == "on_ground"
    assert all(t["cmd0_rad_s"] == 0.0 for t in ground.telemetry(3))  # armed on the ground: rotors at idle
    r = ground.gcs("takeoff", "--height-m", "3")
    assert r.returncode == 0 and "flight mode takeoff" in r.stdout, (r.stdout, r.stderr)
    st = ground.wait("took off", lambda st: st["flight_mode"] == "hold", 20)
    assert st["landed_state"] == "in_air"
    settles(ground, 2.5, 3.5)
    assert ground.gcs("takeoff").returncode == 1  # already in the air
    assert ground.gcs("land").returncode == 0
    st = ground.wait("landed and disarmed", lambda st: not st["armed"], 30)
    assert st["landed_state"] == "on_ground"


def on_the_ground(sitl: Sitl, timeout: float) -> None:
    """The vehicle down: on the ground in the telemetry of 0.2 s running, and low (a vehicle disarmed at 1.9 m,
    below LND_HGT_MAX, is "on the ground" for the instant before it starts to fall)."""
    deadline = time.monotonic() + timeout
    while True:
        t = sitl.telemetry(10)
        if all(s["landed_state"] == "on_ground" and s["height_m"] < 0.3 for s in t):
            return
        assert time.monotonic() < deadline, f"not down on the ground within {timeout:g} s: {t[-1]}"


def healthy_on_the_ground(sitl: Sitl) -> None:
    """What an operator waits for before arming: disarmed and down on the ground with no failsafe active
    (after a touchdown the estimator's height innovation can stay above its limit for a moment)."""
    on_the_ground(sitl, 30)
    sitl.wait("disarmed on the ground, no failsafe", lambda st: not st["armed"] and st["landed_state"] == "on_ground"
              and not st["failsafe"], 30)


def test_ground_start_over_mavlink_takeoff_land_and_a_forced_disarm(ground):
    healthy_on_the_ground(ground)
    c = connect(f"udpin:127.0.0.1:{ground.gcs_port}", wait_s=10)
    try:
        assert command_resent(c, ground.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        # param7 NaN: NAV_TKO_HGT (2.5 m) above home
        ack = command_resent(c, ground.system, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        ground.wait("took off", lambda st: st["flight_mode"] == "hold", 20)
        settles(ground, 2.0, 3.0)
        assert command_resent(c, ground.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_DENIED
        assert command_resent(c, ground.system, M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        ground.wait("landed and disarmed", lambda st: not st["armed"], 30)
        healthy_on_the_ground(ground)
        # again, to 4 m above mean sea level + home, then forced down
        assert command_resent(c, ground.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        home_alt = ground.status()["home"][2]
        ack = command_resent(c, ground.system, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, home_alt + 2.0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        ground.wait("took off", lambda st: st["flight_mode"] == "hold", 20)
        ack = command_resent(c, ground.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        ground.wait("forced down", lambda st: not st["armed"], 5)
        assert "forced disarm in the air" in ground.output()
        on_the_ground(ground, 10)  # fallen to the ground
    finally:
        c.close()


def test_armed_on_the_ground_and_left_there_it_disarms_after_com_disarm_prflt(ground):
    healthy_on_the_ground(ground)
    r = ground.gcs("param", "set", "COM_DISARM_PRFLT", "2")
    assert r.returncode == 0, r.stderr
    try:
        assert ground.gcs("arm").returncode == 0
        ground.wait("idle on the ground", lambda st: st["armed"] and st["flight_mode"] == "idle", 5)
        st = ground.wait("disarmed by itself", lambda st: not st["armed"], 10)
        assert st["landed_state"] == "on_ground"
        assert "disarmed: no takeoff within COM_DISARM_PRFLT = 2 s of arming" in ground.output()
    finally:
        assert ground.gcs("param", "set", "COM_DISARM_PRFLT", "10").returncode == 0
