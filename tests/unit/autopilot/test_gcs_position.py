"""The MAVLink link's position messages (autopilot/links/mavlink_gcs/position.py) and its modes
(autopilot/links/mavlink_gcs/modes.py): units and fields of each message, what is sent before home and for a
non-finite estimate, the HEARTBEAT's custom_mode as MAVSDK and MAVProxy decode it, and MAV_CMD_DO_SET_MODE
with the offboard loss timeout, for any parameters a ground station may send."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.links.mavlink_gcs import modes as gm
from autopilot.links.mavlink_gcs import position as gp
from autopilot.links.mavlink_gcs import streams as gs
from protocols.kinds import FlightMode
from tests.unit.autopilot.test_record import record

pytestmark = pytest.mark.unit
M = mavlink
HOME = (47.3977, 8.5456, 488.0)
TRIM = (5.0, 5.0, 5.0)


def pack(msg) -> bytes:
    return msg.pack(M.MAVLink(None, 1, 1))


def rec(**over):
    base = dict(home=HOME, pos_ned=(10.0, -5.0, -3.0), vel_ned=(1.0, 2.0, -0.5), attitude_ned=(0.0, 0.0, 1.0),
                gps=(47.3978, 8.5455, 491.0, (1.0, 0.0, 0.0)), gps_count=3, time_usec=1_000_000, landed_state=2,
                cmd=TRIM)
    base.update(over)
    return record(**base)


def test_global_position_is_home_plus_the_local_position_in_mavlink_units():
    m = gp.global_position_int(rec(), 1234)
    assert m.time_boot_ms == 1234
    assert m.lat == pytest.approx((HOME[0] + math.degrees(10.0 / 6378137.0)) * 1e7, abs=1)
    assert m.lon < HOME[1] * 1e7  # 5 m west
    assert (m.alt, m.relative_alt) == (491000, 3000)  # mm AMSL, mm above home
    assert (m.vx, m.vy, m.vz) == (100, 200, -50)  # cm/s NED
    assert m.hdg == round(math.degrees(1.0) * 100)  # cdeg
    assert gp.global_position_int(rec(home=None), 0) is None  # no global position before home


def test_local_position_gps_home_landed_state_hud_and_altitude():
    loc = gp.local_position_ned(rec(), 5)
    assert (loc.x, loc.y, loc.z, loc.vx, loc.vy, loc.vz) == (10.0, -5.0, -3.0, 1.0, 2.0, -0.5)
    g = gp.gps_raw_int(rec())
    assert (g.fix_type, g.lat, g.lon, g.alt, g.vel, g.cog) == (3, 473978000, 85455000, 491000, 100, 0)
    assert gp.gps_raw_int(rec(gps=None)).fix_type == M.GPS_FIX_TYPE_NO_GPS
    h = gp.home_position(HOME, 7)
    assert (h.latitude, h.longitude, h.altitude, h.x, h.y, h.z) == (473977000, 85456000, 488000, 0.0, 0.0, 0.0)
    assert gp.home_position(None, 7) is None
    assert gp.extended_sys_state(rec(landed_state=2, flight_mode="hold")).landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert gp.extended_sys_state(rec(landed_state=2, flight_mode="land")).landed_state == M.MAV_LANDED_STATE_LANDING
    assert gp.extended_sys_state(rec(landed_state=2, flight_mode="takeoff")).landed_state == M.MAV_LANDED_STATE_TAKEOFF
    assert gp.extended_sys_state(rec(landed_state=1, flight_mode="land")).landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert gp.extended_sys_state(rec(landed_state=99)).landed_state == M.MAV_LANDED_STATE_UNDEFINED
    hud = gp.vfr_hud(rec(), TRIM)
    assert hud.groundspeed == pytest.approx(math.hypot(1.0, 2.0)) and hud.climb == 0.5 and hud.alt == 491.0
    assert hud.throttle == 50 and hud.heading == round(math.degrees(1.0))  # hover thrust is 50 %
    a = gp.altitude(rec(), 9)
    assert (a.altitude_amsl, a.altitude_local, a.altitude_relative) == (491.0, 3.0, 3.0)
    assert math.isnan(a.altitude_terrain) and math.isnan(gp.altitude(rec(home=None), 9).altitude_amsl)


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e4, 1e4))
vec = st.tuples(finite_or_not, finite_or_not, finite_or_not)


@settings(max_examples=100, deadline=None)
@given(pos=vec, vel=vec, yaw=finite_or_not, gps=st.none() | st.tuples(finite_or_not, finite_or_not, finite_or_not,
                                                                       vec), cmd=vec)
def test_any_estimate_makes_messages_that_pack(pos, vel, yaw, gps, cmd):
    """A diverging estimate (or a fix of any value) never stops a stream: every message packs."""
    r = rec(pos_ned=pos, vel_ned=vel, attitude_ned=(0.0, 0.0, yaw), gps=gps, cmd=cmd)
    for msg in (gp.global_position_int(r, 1), gp.local_position_ned(r, 1), gp.gps_raw_int(r),
                gp.home_position(r.home, 1), gp.extended_sys_state(r), gp.vfr_hud(r, TRIM), gp.altitude(r, 1)):
        assert len(pack(msg)) > 10


def status(flight_mode=FlightMode.HOLD, armed=True, height_hold=True, velocity_hold=False, phase=2):
    return SimpleNamespace(flight_mode=flight_mode, armed=armed, height_hold=height_hold,
                           velocity_hold=velocity_hold, phase=phase)


MAVSDK_PX4_MAIN = {2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 6: "OFFBOARD", 7: "STABILIZED"}


@pytest.mark.parametrize("state, offboard, main, sub", [
    (status(), False, "ALTCTL", 0),
    (status(velocity_hold=True), False, "POSCTL", 0),
    (status(height_hold=False), False, "STABILIZED", 0),
    (status(), True, "OFFBOARD", 0),
    (status(FlightMode.TAKEOFF), True, "AUTO", gm.SUB_AUTO_TAKEOFF),
    (status(FlightMode.LAND), False, "AUTO", gm.SUB_AUTO_LAND),
])
def test_the_custom_mode_is_pxs_layout_and_mavproxy_names_no_ardupilot_mode(state, offboard, main, sub):
    mode = gm.custom_mode(state, offboard)
    assert MAVSDK_PX4_MAIN[(mode >> 16) & 0xFF] == main and mode >> 24 == sub  # as MAVSDK decodes it
    assert (mode >> 8) & 0xFF == state.phase and mode & 0xFF == 0
    hb = M.MAVLink_heartbeat_message(gs.MAV_TYPE, gs.MAV_AUTOPILOT, gs.base_mode(state, offboard), mode, 4, 3)
    assert mavutil.mode_string_v10(hb) == f"Mode({mode})"  # MAVProxy: a number, never an ArduCopter name


class FakeLink:
    """What Modes uses of the link: the core's status and parameters, STATUSTEXT, the setpoints' level."""

    def __init__(self, st) -> None:
        self.st = st
        self.texts: list[str] = []
        self.levels = 0
        self.core = SimpleNamespace(status=lambda: self.st, params=SimpleNamespace(get=lambda name: 1.0))
        self.setpoints = SimpleNamespace(level=self._level)

    def _level(self) -> None:
        self.levels += 1

    def text(self, severity, text, key=None) -> None:
        self.texts.append(text)


def answer(modes: gm.Modes, *p: float) -> list:
    out: list = []
    modes.command(None, tuple(p) + (0.0,) * (7 - len(p)), lambda r: out.append(("ack", r)),
                  lambda reason: out.append(("deny", reason)), lambda kind: out.append(("nav", kind)))
    return out


def test_offboard_needs_a_setpoint_stream_then_stop_or_loss_flies_level():
    link = FakeLink(status())
    modes = gm.Modes(link)
    [(what, reason)] = answer(modes, 1, gm.MAIN_OFFBOARD)
    assert what == "deny" and "no SET_ATTITUDE_TARGET" in reason and not modes.offboard
    modes.on_setpoint()
    assert answer(modes, 129, gm.MAIN_OFFBOARD) == [("ack", M.MAV_RESULT_ACCEPTED)] and modes.offboard
    assert answer(modes, 129, gm.MAIN_AUTO, gm.SUB_AUTO_LOITER) == [("ack", M.MAV_RESULT_ACCEPTED)]  # stop()
    assert not modes.offboard and link.levels == 1
    modes.on_setpoint()
    answer(modes, 1, gm.MAIN_OFFBOARD)
    modes.tick(modes.last_setpoint + 0.5)  # within COM_OF_LOSS_T = 1 s
    assert modes.offboard
    modes.tick(modes.last_setpoint + 1.5)
    assert not modes.offboard and link.levels == 2 and "COM_OF_LOSS_T" in link.texts[-1]
    answer(modes, 1, gm.MAIN_OFFBOARD)
    link.st = status(FlightMode.LAND)  # a landing ends offboard without a level setpoint of its own
    modes.tick()
    assert not modes.offboard and link.levels == 2
    assert answer(modes, 1, gm.MAIN_AUTO, gm.SUB_AUTO_TAKEOFF) == [("nav", "takeoff")]
    assert answer(modes, 1, gm.MAIN_AUTO, gm.SUB_AUTO_LAND) == [("nav", "land")]


@settings(max_examples=200, deadline=None)
@given(p=st.tuples(*[st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-300, 300))] * 3),
       armed=st.booleans(), flight_mode=st.sampled_from(list(FlightMode)), streaming=st.booleans())
def test_any_set_mode_is_answered_once_and_offboard_only_when_checked(p, armed, flight_mode, streaming):
    link = FakeLink(status(flight_mode, armed))
    modes = gm.Modes(link)
    if streaming:
        modes.on_setpoint()
    out = answer(modes, *p)
    assert len(out) == 1  # one answer, whatever was sent
    if modes.offboard:
        assert out == [("ack", M.MAV_RESULT_ACCEPTED)] and armed and flight_mode == FlightMode.HOLD and streaming
        assert p[1] == gm.MAIN_OFFBOARD and int(p[0]) & 1
    if out[0][0] == "deny":
        assert "accepted" in out[0][1] or "refused" in out[0][1]
