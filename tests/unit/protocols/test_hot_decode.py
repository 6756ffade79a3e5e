"""The fast decoder of the per-step HIL messages agrees with pymavlink's and refuses what it cannot check."""

import pytest
from pymavlink.dialects.v20 import common as m

from protocols.mavlink_link import decode_hot

pytestmark = pytest.mark.unit

MAV = m.MAVLink(None, 3, 7)
MSGS = [
    m.MAVLink_hil_sensor_message(123456, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.01, 0.4, 1013.0, 0.0, 10.0,
                                 20.0, 0x1FFF, 0),
    m.MAVLink_hil_actuator_controls_message(99, [0.5 * i - 3.0 for i in range(16)], 128, 1),
    m.MAVLink_hil_actuator_controls_message(100, [0.0] * 16, 0, 0),  # trailing zeros truncated on the wire
    m.MAVLink_hil_state_message(5, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1, 2, 3, 4, 5, 6, 7, 8, 9),
    m.MAVLink_hil_state_quaternion_message(6, [1.0, 0.5, 0.25, 0.125], 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, 6, 7, 8, 9,
                                           10, 11),
    m.MAVLink_hil_gps_message(7, 3, 473977420, 85455940, 500000, 30, 50, 0, 0, 0, 0, 65535, 10, 0, 0),
    m.MAVLink_heartbeat_message(15, 0, 128, 2, 4, 3),
]


@pytest.mark.parametrize("msg", MSGS, ids=lambda x: x.get_type())
def test_fast_decode_equals_pymavlink(msg):
    frame = msg.pack(MAV)
    fast, ref = decode_hot(frame), m.MAVLink(None).decode(bytearray(frame))
    assert fast.to_dict() == ref.to_dict()
    assert (fast.get_srcSystem(), fast.get_srcComponent(), fast.get_seq()) == (3, 7, ref.get_seq())
    assert bytes(fast.get_msgbuf()) == frame


def test_bad_crc_truncation_and_other_types_are_left_to_pymavlink():
    frame = bytearray(MSGS[0].pack(MAV))
    frame[-1] ^= 0x01
    assert decode_hot(bytes(frame)) is None
    assert decode_hot(MSGS[0].pack(MAV)[:-1]) is None
    assert decode_hot(m.MAVLink_param_value_message(b"SAC_KP", 5.0, 9, 54, 0).pack(MAV)) is None
