"""The control loop and the simulator's lockstep resends: a resent datagram is answered with the same reply
and nothing in it is taken in again (a GPS fix applied twice moved the estimate, so a lockstep run paused on
a GPS step was not the run it repeats)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.loop import ControlLoop
from tests.unit.test_core_commands import Vehicle

pytestmark = pytest.mark.unit


class Link:
    """What the loop needs of a link: it records the replies."""

    signing = False
    tlog = None
    skip_ids = frozenset()

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def send_bytes(self, b: bytes) -> None:
        self.sent.append(bytes(b))

    def send(self, m) -> None:
        self.sent.append(m.pack(self.mav))

    def frame(self, *a):  # no fast path: the frames are packed by pymavlink
        return None

    def pack(self, m) -> bytes:
        return m.pack(self.mav)


def datagram(t_us: int) -> list:
    sensor = mavlink.MAVLink_hil_sensor_message(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0,
                                                0.0, 10.0, 15.0, 0x1FFF, 0)
    gps = mavlink.MAVLink_hil_gps_message(t_us, 3, 470000000, 80000000, 10000, 100, 100, 0, 0, 0, 0, 0, 10)
    for m in (sensor, gps):
        m._type = m.get_type()
    return [gps, sensor]


def test_a_resent_datagram_is_answered_and_not_taken_in_again():
    v = Vehicle("imu")
    loop = ControlLoop(v.core, Link(), say=lambda s: None)
    loop.handle(datagram(5_000_000))
    gps_after_first = v.core.status().gps_count
    estimate = v.core.latest
    for _ in range(3):  # the simulator's resends of the same step
        loop.handle(datagram(5_000_000))
    assert v.core.status().gps_count == gps_after_first
    assert v.core.latest == estimate  # not stepped again
    assert loop.stats.resends_answered == 3
    assert len(set(loop.link.sent)) == 1 and len(loop.link.sent) == 4  # the same reply each time
    loop.handle(datagram(5_001_000))  # the next step is taken in
    assert v.core.status().gps_count == gps_after_first + 1
