"""The bound of K in flight (``autopilot/control/gain_bound.py``): the stability limits at longer delays are the full
search's; the holds between a real-time loop's answers, many of them, are the delay measured, over a window
that gives the bound back, and one too long is an outage; the bound in force clips K, keeps it aside for when
the bound rises and keeps the rest of the law's state; lockstep, ``SAC_K_DLY_EN = 0``
and a loop on time leave the binding's bound alone; any sequence of answer times (they come from the
simulator) keeps K within a bound in (0, the binding's]."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control.gain_bound import DELAY_GRID, MIN_HOLDS, WINDOW_BLOCKS, LoopDelay
from autopilot.control.stability import sac_delay_limits, sac_gain_range
from autopilot.laws import InForce
from autopilot.params import PARAMS, ParamStore
from autopilot.params.binding import bind
from protocols.kinds import Kinematics

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
RATE = 1000.0
GAINS = (7.72, 5.0, 0.5, 0.5, 0.1, 10.0)  # loop gain, KP, KI, KD, PFC q, PFC p


def _laws(delay_samples: int = 2, **params) -> InForce:
    store = ParamStore(PARAMS)
    for name, value in params.items():
        store.set(name, value)
    return InForce(store, rate_hz=RATE, delay_samples=delay_samples, kinematics=Kinematics.QUATERNION,
                   say=lambda s: None)


def _answer_every(laws: InForce, hold: int, seconds: float, t0_us: int = 0) -> int:
    """Answers ``hold`` samples apart for ``seconds`` of sensor time; returns the last time (us)."""
    t = t0_us
    for _ in range(int(seconds * RATE / hold)):
        t += hold * 1000
        laws.answered(t, t * 1e-6)
    return t


def test_the_limits_at_longer_delays_are_the_full_searchs_and_fall_with_the_delay():
    grid = (2, 5, 9, 20, 40)
    fast = sac_delay_limits(RATE, grid, *GAINS)
    full = [sac_gain_range(RATE, d, *GAINS)[1] for d in grid]
    assert fast == pytest.approx(full, rel=1.1e-2)  # to 1 %
    assert all(b < a for a, b in zip(fast, fast[1:], strict=False))
    assert all(f <= g for f, g in zip(fast[1:], full[1:], strict=True))  # from the stable side
    with pytest.raises(ValueError, match="increasing"):
        sac_delay_limits(RATE, (4, 2), *GAINS)


def _held(d: LoopDelay, t: int, hold: int, times: int) -> int:
    """``times`` answers each held ``hold`` samples, every other one on time; the last time (us)."""
    for _ in range(times):
        t += hold * 1000
        d.answered(t)
        t += 1000
        d.answered(t)
    return t


def test_a_delay_the_loop_keeps_living_with_is_the_delay_and_the_window_gives_it_back():
    d = LoopDelay(RATE, base=2, outage_s=0.1)
    t = _held(d, 0, 1, 3)
    assert d.samples == 2  # answered on time: the design delay
    t = _held(d, t, 30, 1)  # one 30 ms hold (a log seal, say): not a delay the law lives with
    assert d.samples == 2 and d.worst_hold == 30
    t = _held(d, t, 30, MIN_HOLDS - 2)
    assert d.samples == 2
    t = _held(d, t, 30, 1)  # the tenth hold of the window: a delay of 2 + 30 - 1, on the grid at 32
    assert d.samples == 32
    t = _held(d, t, 5, 50)  # many shorter holds: the longest delay at least MIN_HOLDS answers had stands
    assert d.samples == 32
    for _ in range(WINDOW_BLOCKS * 1000 - 1700):
        t += 1000
        d.answered(t)
    assert d.samples == 32  # still within the window
    for _ in range(2000):
        t += 1000
        d.answered(t)
    assert d.samples == 2 and d.worst_hold == 30  # given back; the run's worst is kept
    d.answered(5_000)  # time went back: a new session starts a new time base, no hold measured
    d.answered(6_000)
    assert d.samples == 2


def test_a_hold_beyond_the_grid_or_the_sensor_timeout_is_an_outage_not_a_delay():
    d = LoopDelay(RATE, base=2, outage_s=0.1)
    assert d.outage_hold == 63  # the grid ends at a delay of 64
    d.answered(0)
    t = _held(d, 0, 616, 20)  # the stall of a log seal on the loop's thread, twenty times
    assert d.samples == 2 and d.outages == 20 and d.longest_outage_s == pytest.approx(0.616)
    assert d.worst_hold == 1  # outages are not holds
    slow = LoopDelay(100.0, base=2, outage_s=0.1)  # at 100 Hz the sensor timeout (10 samples) comes first
    assert slow.outage_hold == 10
    t = 0
    slow.answered(t)
    for _ in range(MIN_HOLDS):
        t += 200_000
        slow.answered(t)
    assert slow.samples == 2 and slow.outages == MIN_HOLDS
    d.answered(t + 2**62)  # a jump of any size (HIL_SENSOR's time is a uint64) is an outage, taken at once
    assert d.outages == 21 and d.samples == 2


def test_a_loop_held_up_clips_k_to_the_limit_of_its_delay_and_keeps_the_rest_of_the_law():
    said: list[str] = []
    laws = _laws()
    laws.bound.say = said.append
    b = laws.binding
    limits = dict(b.delay_limits)
    assert tuple(limits) == DELAY_GRID and limits[2] == b.k_max
    axes = (laws.controller.roll, laws.controller.pitch)
    for _ in range(400):  # the pitch axis adapts up to its bound
        axes[1].update(0.001, 0.5, 0.0)
    assert axes[1].k == pytest.approx(b.k_max)
    integral = axes[1].status()["integral"]
    t = _answer_every(laws, 1, 1.0)
    assert laws.bound.in_force == b.k_max  # on time: the binding's bound
    t = _answer_every(laws, 25, 1.0, t)  # held up 25 samples at a time: a delay of 26 -> the limit at 32
    assert laws.bound.in_force == limits[32] and [a.gains()["k_max"] for a in axes] == [limits[32]] * 2
    assert axes[1].k == axes[0].k == limits[32]  # both clipped (roll from K0 = 50)
    assert axes[1].k_kept == pytest.approx(b.k_max) and axes[0].k_kept == 50.0  # kept aside
    assert axes[1].status()["integral"] == integral
    snap = laws.bound.snapshot()
    assert snap["delay_lowered"] >= 1 and snap["worst_hold_samples"] == 25
    assert any("holds the loop up" in s for s in said) and laws.bound.notices.total >= 1
    t = _answer_every(laws, 1, WINDOW_BLOCKS + 1.0, t)
    assert laws.bound.in_force == b.k_max  # the host stopped: the bound is back a window later, and said
    assert laws.bound.snapshot()["delay_restored"] >= 1 and "is down to 2 samples" in said[-1]
    for a in axes:
        a.set_gains(dead_zone=1e9, sigma=0.0)  # no adaptation: what moves K now is the return alone
    ks = []
    for _ in range(1100):  # K returns to what it was, ramped over K_RAMP_S
        for a in axes:
            a.update(0.001, 0.0, 0.0)
        ks.append(axes[1].k)
    assert ks[0] < 0.1 * b.k_max and ks[499] == pytest.approx(0.5 * (limits[32] + b.k_max), rel=0.01)
    assert axes[1].k == pytest.approx(b.k_max) and axes[0].k == pytest.approx(50.0)
    assert axes[1].k_kept is None and all(y >= x for x, y in zip(ks, ks[1:], strict=False))


def test_a_limit_cycle_under_the_delays_bound_expires_with_it():
    laws = _laws()
    b = laws.binding
    limits = dict(b.delay_limits)
    t = _answer_every(laws, 7, 1.0)  # a delay of 8
    assert laws.bound.in_force == limits[8]
    laws.limit_cycle(1.0)
    assert laws.bound.in_force == pytest.approx(0.5 * limits[8]) and laws.bound.cycle is not None
    _answer_every(laws, 1, WINDOW_BLOCKS + 1.0, t)
    assert laws.bound.cycle is None and laws.bound.in_force == b.k_max  # not halved until the next arming
    laws.limit_cycle(9.0)  # on time: a limit cycle's ceiling stands until the next arming
    _answer_every(laws, 1, WINDOW_BLOCKS + 1.0, t + 10_000_000)
    assert laws.bound.in_force == pytest.approx(0.5 * b.k_max)


def test_lockstep_the_switch_off_and_an_explicit_bound_on_time_are_left_alone():
    for laws in (_laws(delay_samples=0), _laws(SAC_K_DLY_EN=0)):
        assert laws.binding.delay_limits == ()
        _answer_every(laws, 40, 1.0)
        assert laws.bound.in_force == laws.binding.k_max
    laws = _laws(SAC_K_MAX=500.0)
    assert laws.binding.k_max == 500.0
    t = _answer_every(laws, 1, 1.0)
    assert laws.bound.in_force == 500.0  # the design delay: the operator's bound stands
    _answer_every(laws, 3, 1.0, t)
    assert laws.bound.in_force == dict(laws.binding.delay_limits)[4]


def test_the_pid_has_no_adaptive_gain_to_bound():
    laws = _laws(CTL_TYPE=1)
    _answer_every(laws, 40, 1.0)
    assert laws.controller_kind == "pid" and laws.bound.in_force is None


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2**64 - 1), min_size=1, max_size=60))
def test_any_answer_times_keep_k_within_a_bound_no_larger_than_the_bindings(times):
    laws = _laws()
    top = laws.binding.k_max
    for i, t in enumerate(times):
        laws.answered(t, i * 0.001)
        laws.controller.pitch.update(0.001, 0.5, 0.0)
        bound = laws.bound.in_force
        assert 0.0 < bound <= top
        assert laws.controller.pitch.k <= bound and laws.controller.roll.k <= bound
    assert bind(laws.binding.values, rate_hz=RATE, delay_samples=2).k_max == top  # the binding is untouched


def test_a_delay_at_which_no_k_is_stable_keeps_the_last_bound_that_has_one():
    from autopilot.control import gain_bound
    from autopilot.params import binding

    class NoneBeyond16:  # what computes the limits (control/limits_process.py): none stable from 16 on
        def delay_limits(self, rate, grid, *g):
            return tuple(100.0 / d if d < 16 else 0.0 for d in grid)

    values = ParamStore(PARAMS).as_dict()
    limits = binding.delay_limits(values, RATE, 2, 7.72, NoneBeyond16())
    assert [d for d, _ in limits] == [d for d in DELAY_GRID if d < 16]
    bound = gain_bound.GainBound(RATE, 2, say=lambda s: None)
    t = 0
    bound.delay.answered(t)
    for _ in range(gain_bound.MIN_HOLDS):
        t += 40_000  # held 40 samples at a time: beyond the last stable delay
        bound.delay.answered(t)
    assert bound.delay_ceiling(limits) == limits[-1][1] > 0.0
