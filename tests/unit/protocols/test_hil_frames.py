"""The directly packed per-step frames are byte for byte what pymavlink packs, and fall back on signed links; the
readers give back in SI units what the builders packed; the HEARTBEATs name their senders."""

import math

import pytest
from pymavlink.dialects.v20 import common as m

from protocols import hil
from protocols.frames import euler_to_quat
from protocols.mavlink_link import MavlinkLink

pytestmark = pytest.mark.unit


@pytest.fixture()
def link():
    ln = MavlinkLink("udpin:127.0.0.1:0", 3, 220)
    yield ln
    ln.close()


def ref(msg, seq):
    mav = m.MAVLink(None, 3, 220)
    mav.seq = seq
    return msg.pack(mav)


def test_frames_equal_pymavlink(link):
    c = hil.ClampCounter()
    acc, gyro, mag = (0.1, -0.2, -9.8), (0.01, 0.0, -0.03), (0.2, 0.0, 0.4)
    cases = [
        (lambda: hil.hil_sensor_frame(link, 12345, acc, gyro, mag, 1013.2, 488.0, 15.0, 0x1FFF),
         hil.hil_sensor(12345, acc, gyro, mag, 1013.2, 488.0, 15.0, 0x1FFF)),
        (lambda: hil.hil_actuator_controls_frame(link, 777, [0.5, -3.5, 46.0, 0.1, 0.0], 160, 1),
         hil.hil_actuator_controls(777, [0.5, -3.5, 46.0, 0.1, 0.0], 160, 1)),
        (lambda: hil.hil_actuator_controls_frame(link, 778, [0.0] * 16, 0, 0),
         hil.hil_actuator_controls(778, [0.0] * 16, 0, 0)),
        (lambda: hil.hil_state_frame(link, 9, (0.2, -3.1, 7.5), (1.0, 2.0, 3.0), 47.3, 8.5, 488.2,
                                     (1.0, -2.0, 400.0), acc, c),
         hil.hil_state(9, (0.2, -3.1, 7.5), (1.0, 2.0, 3.0), 47.3, 8.5, 488.2, (1.0, -2.0, 400.0), acc,
                       hil.ClampCounter())),
        (lambda: hil.hil_state_quaternion_frame(link, 10, (0.9, 0.1, 0.2, math.sqrt(1 - 0.86)), (1.0, 2.0, 3.0),
                                                47.3, 8.5, 488.2, (1.0, -2.0, 3.0), acc, c),
         hil.hil_state_quaternion(10, (0.9, 0.1, 0.2, math.sqrt(1 - 0.86)), (1.0, 2.0, 3.0), 47.3, 8.5, 488.2,
                                  (1.0, -2.0, 3.0), acc, hil.ClampCounter())),
    ]
    for build, msg in cases:
        seq = link.mav.seq
        assert build() == ref(msg, seq), msg.get_type()
        assert link.mav.seq == (seq + 1) % 256
    assert c.fields >= 1  # 400 m/s was clamped, and counted


def test_signed_links_fall_back_to_pymavlink(link):
    link.enable_signing(bytes(range(32)))
    frame = hil.hil_actuator_controls_frame(link, 5, [1.0], 0, 0)
    assert frame[2] & 1  # the signed flag
    assert len(frame) == frame[1] + 12 + 13


def _decode(frame):
    return m.MAVLink(None).decode(bytearray(frame))


def test_the_readers_give_back_in_si_what_the_builders_packed(link):
    """Decoding where encoding is: each reader inverts its builder to the resolution of the wire."""
    c = hil.ClampCounter()
    acc, gyro, mag = (0.1, -0.2, -9.8), (0.01, 0.0, -0.03), (0.2, 0.0, 0.4)
    s = hil.read_sensor(_decode(hil.hil_sensor_frame(link, 12345, acc, gyro, mag, 1013.25, 488.0, 15.0, 0x1FFF)))
    assert s.time_usec == 12345 and s.pressure_alt_m == 488.0 and s.temperature_c == 15.0
    for got, sent in ((s.accel, acc), (s.gyro, gyro), (s.mag, mag)):
        assert got == pytest.approx(sent, rel=1e-6)  # float32 on the wire
    g = hil.read_gps(_decode(link.pack(hil.hil_gps(2_500_000, 47.3977419, 8.5455938, 488.25, (1.23, -4.56, 0.78),
                                                   c))))
    assert g.time_s == 2.5 and g.lat_deg == pytest.approx(47.3977419, abs=1e-7)
    assert g.lon_deg == pytest.approx(8.5455938, abs=1e-7) and g.alt_m == pytest.approx(488.25, abs=1e-3)
    assert g.vel_ned == pytest.approx((1.23, -4.56, 0.78), abs=0.005)
    euler, rates, vel = (0.2, -0.3, 1.5), (0.1, 0.2, 0.3), (1.0, -2.0, 3.0)
    t = hil.read_state(_decode(hil.hil_state_frame(link, 9, euler, rates, 47.3, 8.5, 488.2, vel, acc, c)))
    assert t.euler_ned == pytest.approx(euler, rel=1e-6) and t.rates_frd == pytest.approx(rates, rel=1e-6)
    assert t.geodetic == pytest.approx((47.3, 8.5, 488.2), abs=1e-3) and t.vel_ned == pytest.approx(vel, abs=0.01)
    q = euler_to_quat(*euler)
    tq = hil.read_state_quaternion(_decode(hil.hil_state_quaternion_frame(link, 10, q, rates, 47.3, 8.5, 488.2, vel,
                                                                          acc, c)))
    assert tq.euler_ned == pytest.approx(euler, abs=1e-6) and tq.time_s == pytest.approx(1e-5)
    assert tq.geodetic == pytest.approx((47.3, 8.5, 488.2), abs=1e-3) and tq.vel_ned == pytest.approx(vel, abs=0.01)


def test_the_heartbeats_name_who_is_who():
    sim = hil.simulator_heartbeat(0x1234_02)
    assert (sim.type, sim.autopilot, sim.system_status, sim.custom_mode) == (
        m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_INVALID, m.MAV_STATE_ACTIVE, 0x1234_02)
    for armed, state in ((True, m.MAV_STATE_ACTIVE), (False, m.MAV_STATE_STANDBY)):
        ap = hil.autopilot_heartbeat(160, armed)
        assert (ap.type, ap.autopilot, ap.base_mode, ap.system_status) == (
            m.MAV_TYPE_TRICOPTER, m.MAV_AUTOPILOT_GENERIC, 160, state)
