"""The stability limits of a real-time binding, searched in a child process (``control/limits_process.py``):
the same values and the same refusals as in process, a binding made through it equal to one made here, the
binding thread's own CPU a small part of the search (it waits without the interpreter's lock), and a child
that dies replaced at the next request."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

from autopilot.control.limits_process import IN_PROCESS, ProcessLimits
from autopilot.laws import InForce
from autopilot.params import PARAMS, ParamStore
from autopilot.params.binding import BindError, bind
from protocols.kinds import Kinematics

pytestmark = pytest.mark.unit

RATE = 1000.0
GAINS = (7.72, 5.0, 0.5, 0.5, 0.1, 10.0)  # loop gain, KP, KI, KD, PFC q, PFC p


@pytest.fixture
def limits():
    p = ProcessLimits(say=lambda s: None)
    yield p
    p.close()


def test_the_childs_limits_are_the_in_process_ones_bit_for_bit(limits):
    for delay in (0, 1, 2, 7):
        assert limits.gain_limit(RATE, delay, *GAINS) == IN_PROCESS.gain_limit(RATE, delay, *GAINS)
    grid = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
    assert limits.delay_limits(RATE, grid, *GAINS) == IN_PROCESS.delay_limits(RATE, grid, *GAINS)
    assert limits.asked == 5 and limits.fell_back == 0
    limits.gain_limit(RATE, 2, *GAINS)  # asked before: from the cache, not the child
    assert limits.asked == 5


def test_the_child_refuses_what_the_in_process_search_refuses_with_the_same_error(limits):
    with pytest.raises(ValueError) as here:
        IN_PROCESS.gain_limit(RATE, -1, *GAINS)
    with pytest.raises(ValueError) as there:
        limits.gain_limit(RATE, -1, *GAINS)
    assert str(there.value) == str(here.value)
    with pytest.raises(ValueError, match="increasing"):
        limits.delay_limits(RATE, (4, 2), *GAINS)


def test_a_binding_made_through_the_child_equals_one_made_here(limits):
    values = ParamStore(PARAMS).as_dict() | {"SAC_KP": 5.25}
    here = bind(values, rate_hz=RATE, delay_samples=1)
    there = bind(values, rate_hz=RATE, delay_samples=1, limits=limits)
    fields = [f.name for f in dataclasses.fields(here) if f.name != "mixer"]  # the mixer has no equality
    assert [getattr(there, f) for f in fields] == [getattr(here, f) for f in fields]
    assert there.delay_limits and there.k_limit is not None
    bad = values | {"SAC_KP": 0.0, "SAC_KI": 0.0, "SAC_KD": 0.0}  # no frozen K stabilises: refused alike
    refusals = []
    for lim in (IN_PROCESS, limits):
        with pytest.raises(BindError) as e:
            bind(bad, rate_hz=RATE, delay_samples=1, limits=lim)
        refusals.append(str(e.value))
    assert refusals[0] == refusals[1]


def test_a_real_time_binding_leaves_its_thread_idle_while_the_child_searches():
    """In real time (``defer``) a new gain's binding costs its thread (the zenoh request thread preparing a
    set) a small part of the search's CPU: the search, 50 to 100 ms of Python here, runs in the child."""
    store = ParamStore(PARAMS)
    laws = InForce(store, rate_hz=RATE, delay_samples=1, kinematics=Kinematics.QUATERNION, say=lambda s: None,
                   defer=True)
    laws.propose({"SAC_KP": 4.0})  # the child started and warmed up
    spent = {}

    def prepare(kp: float) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        laws.propose({"SAC_KP": kp})
        spent[kp] = (time.perf_counter() - wall, time.thread_time() - cpu)

    for kp in (4.1, 4.2, 4.3):  # never bound before: each searches its limits
        t = threading.Thread(target=prepare, args=(kp,))
        t.start()
        t.join(30)
    cpu_here = [c for _, c in spent.values()]
    t0 = time.thread_time()
    bind(store.as_dict() | {"SAC_KP": 4.4}, rate_hz=RATE, delay_samples=1)  # the same search in this thread
    cpu_search = time.thread_time() - t0
    assert len(spent) == 3 and laws.limits.asked >= 6, (spent, laws.limits.asked)
    assert max(cpu_here) < 0.25 * cpu_search, (cpu_here, cpu_search)
    laws.limits.close()


def test_a_child_that_died_is_replaced_at_the_next_request(limits):
    limits.gain_limit(RATE, 2, *GAINS)
    first = limits._proc
    first.kill()
    first.wait(5)
    assert limits.gain_limit(RATE, 3, *GAINS) == IN_PROCESS.gain_limit(RATE, 3, *GAINS)
    assert limits._proc.pid != first.pid and limits._proc.poll() is None  # a new child answered it
    assert limits.fell_back == 0 and limits.asked == 2
