"""The bound of K in flight (``autopilot/gain_bound.py``): the stability limits at longer delays are the full
search's; the holds between a real-time loop's answers are the delay measured, over a window that gives the
bound back; the bound in force clips K and keeps the rest of the law's state; lockstep, ``SAC_K_DLY_EN = 0``
and a loop on time leave the binding's bound alone; any sequence of answer times (they come from the
simulator) keeps K within a bound in (0, the binding's]."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.binding import bind
from autopilot.control.stability import sac_delay_limits, sac_gain_range
from autopilot.gain_bound import DELAY_GRID, WINDOW_BLOCKS, LoopDelay
from autopilot.laws import InForce
from autopilot.params import PARAMS, ParamStore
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


def test_the_holds_between_answers_are_the_delay_and_the_window_gives_it_back():
    d = LoopDelay(RATE, base=2)
    t = 0
    for step in (1, 1, 1):
        t += step * 1000
        d.answered(t)
    assert d.samples == 2  # answered on time: the design delay
    t += 30_000  # a 30 ms hold
    d.answered(t)
    assert d.samples == 2 + 30 - 1 and d.worst_hold == 30
    for _ in range(WINDOW_BLOCKS * 1000 - 100):
        t += 1000
        d.answered(t)
    assert d.samples == 31  # still within the window
    for _ in range(1200):
        t += 1000
        d.answered(t)
    assert d.samples == 2 and d.worst_hold == 30  # given back; the run's worst is kept
    d.answered(5_000)  # time went back: a new session starts a new time base, no hold measured
    d.answered(6_000)
    assert d.samples == 2
    d.answered(2**62)  # a jump of any size (HIL_SENSOR's time is a uint64) is one hold, taken at once
    assert d.samples == 2 + round((2**62 - 6_000) / 1000) - 1
    d.answered(2**62 + 1000)
    assert d.worst_hold > 10**15


def test_a_loop_held_up_clips_k_to_the_limit_of_its_delay_and_keeps_the_rest_of_the_law():
    laws = _laws()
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
    assert axes[1].status()["integral"] == integral
    assert laws.bound.snapshot()["delay_lowered"] >= 1 and laws.bound.snapshot()["worst_hold_samples"] == 25
    _answer_every(laws, 200, 1.0, t)  # beyond the grid: the last limit
    assert laws.bound.in_force == limits[64]
    t = _answer_every(laws, 1, WINDOW_BLOCKS + 1.0, t + 200_000)
    assert laws.bound.in_force == b.k_max  # the host stopped: the bound is back a window later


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


def test_a_delay_at_which_no_k_is_stable_keeps_the_last_bound_that_has_one(monkeypatch):
    from autopilot import binding, gain_bound

    monkeypatch.setattr(binding, "sac_delay_limits", lambda rate, grid, *g: tuple(
        100.0 / d if d < 16 else 0.0 for d in grid))
    values = ParamStore(PARAMS).as_dict()
    limits = binding.delay_limits(values, RATE, 2, 7.72)
    assert [d for d, _ in limits] == [d for d in DELAY_GRID if d < 16]
    bound = gain_bound.GainBound(RATE, 2, say=lambda s: None)
    t = 0
    for _ in range(10):
        t += 40_000  # held 40 samples at a time: beyond the last stable delay
        bound.delay.answered(t)
    assert bound.delay_ceiling(limits) == limits[-1][1] > 0.0
