"""The control loop and the simulator's lockstep resends: a resent datagram is answered with the same reply
and nothing in it is taken in again (a GPS fix applied twice moved the estimate, so a lockstep run paused on
a GPS step was not the run it repeats); an older datagram is stale, and a new simulator session is the one its
HEARTBEAT signals.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.loop import ControlLoop
from protocols import channels as ch
from protocols.addresses import SIMULATOR_COMPONENT_ID
from tests.unit.autopilot.test_core_commands import Vehicle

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


def heartbeat(phase: int, session: int):
    """The simulator's HEARTBEAT, decoded (with the simulator's component id in its header)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=SIMULATOR_COMPONENT_ID)
    return mav.decode(bytearray(mavlink.MAVLink_heartbeat_message(0, 8, 0, ch.sim_mode(phase, session), 4, 3)
                                .pack(mav)))


def test_a_sample_older_than_the_step_taken_is_dropped_not_stepped_on():
    """A late or duplicated datagram of an earlier step: counted, never answered, nothing in it taken in."""
    v = Vehicle("imu")
    loop = ControlLoop(v.core, Link(), say=lambda s: None)
    loop.handle([heartbeat(ch.PHASE_FLIGHT, 77), *datagram(5_000_000)])
    loop.handle(datagram(5_001_000))
    before = (v.core.status().gps_count, v.core.latest, len(loop.link.sent))
    for t in (5_000_000, 4_999_000, 1_000):  # the step before, and older ones
        loop.handle(datagram(t))
    assert (v.core.status().gps_count, v.core.latest, len(loop.link.sent)) == before
    st = loop.stats.snapshot()
    assert st["stale_samples"] == 3 and st["cycles"] == 2 and st["new_sessions"] == 0
    loop.handle(datagram(5_002_000))  # and the next step is taken as usual
    assert loop.stats.cycles == 3 and v.core.latest.time_usec == 5_002_000


def test_a_new_session_is_the_one_the_simulator_signals():
    """Time going back starts a new session only with a new session id in the HEARTBEAT; afterwards, datagrams
    of the session that ended are dropped."""
    said = []
    v = Vehicle("imu")
    loop = ControlLoop(v.core, Link(), say=said.append)
    loop.handle([heartbeat(ch.PHASE_FLIGHT, 5), *datagram(9_000_000)])  # the first id is adopted, nothing reset
    assert loop.stats.new_sessions == 0 and loop.stats.cycles == 1
    loop.handle([heartbeat(ch.PHASE_HOLD, 6), *datagram(1_000)])  # a restarted simulator: a new time base
    assert loop.stats.new_sessions == 1 and loop.stats.cycles == 2 and v.core.latest.time_usec == 1_000
    assert any("a new simulator session" in s for s in said)
    loop.handle(datagram(2_000))
    loop.handle([heartbeat(ch.PHASE_FLIGHT, 5), *datagram(9_001_000)])  # a late datagram of the old session
    st = loop.stats.snapshot()
    assert st["ended_session_datagrams"] == 1 and st["cycles"] == 3 and v.core.latest.time_usec == 2_000
    assert st["stale_samples"] == 0 and st["new_sessions"] == 1


EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                         HealthCheck.function_scoped_fixture])
@given(order=st.lists(st.integers(1, 40), min_size=1, max_size=60))
def test_whatever_the_order_of_arrival_each_newer_sample_is_stepped_once_and_nothing_older(order):
    """Datagrams of one session in any order, lost, duplicated or late: the loop steps exactly the samples
    newer than every one before them, answers copies of the last one, and counts the rest as stale."""
    v = Vehicle("truth")
    loop = ControlLoop(v.core, Link(), say=lambda s: None)
    stepped, resends, stale, newest = [], 0, 0, None
    for k in order:
        if newest is None or k > newest:
            stepped.append(k)
            newest = k
        elif k == newest:
            resends += 1
        else:
            stale += 1
        loop.handle([heartbeat(ch.PHASE_FLIGHT, 9), *datagram(k * 1000)])
    st_ = loop.stats.snapshot()
    assert (st_["cycles"], st_["resends_answered"], st_["stale_samples"]) == (len(stepped), resends, stale)
    assert v.core.latest.time_usec == newest * 1000 and st_["new_sessions"] == 0
    assert len(loop.link.sent) == len(stepped) + resends  # a stale sample is never answered


class Backlog(Link):
    """A link with datagrams already waiting (a loop that the host held up)."""

    def __init__(self, waiting: list) -> None:
        super().__init__()
        self.waiting = list(waiting)

    def recv_nowait(self):
        return self.waiting.pop(0) if self.waiting else None


def test_real_time_behind_steps_on_every_sample_and_answers_only_the_newest():
    v = Vehicle("imu", lockstep=False)
    times = [6_000_000 + 1000 * i for i in range(6)]
    link = Backlog([datagram(t) for t in times[1:]])
    loop = ControlLoop(v.core, link, say=lambda s: None)
    count0 = v.core.status().sensor_count
    loop._handle_newest(datagram(times[0]))
    assert v.core.status().sensor_count == count0 + 6  # every sample stepped on, in order
    assert v.core.latest.time_usec == times[-1]
    replies = [mavlink.MAVLink(None).decode(bytearray(b)) for b in link.sent]
    assert [r.time_usec for r in replies] == [times[-1]]  # one reply: to the newest
    assert loop.stats.unanswered_samples == 5
    link.waiting = []
    loop._handle_newest(datagram(times[-1] + 1000))  # not behind: every sample answered again
    assert len(link.sent) == 2 and loop.stats.unanswered_samples == 5
