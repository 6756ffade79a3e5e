"""The directly packed per-step frames are byte for byte what pymavlink packs, and fall back on signed links."""

import math

import pytest
from pymavlink.dialects.v20 import common as m

from protocols import hil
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
