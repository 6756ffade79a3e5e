"""``[simulator.actuators] delay_steps``: the simulator applies each actuator command that many steps late (the
command before the first one, the initial rotor speeds, fills the gap); the key is validated like the others."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing.schema import ConfigError
from protocols import channels as ch
from simulator import config as simconfig
from simulator.world import World

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
INITIAL = (6.0, 5.0, 4.0)


def _world(delay: int) -> World:
    cfg = simconfig.parse({"hold_s": 0.0, "start_altitude_m": 100.0, "sensors": {"noise": False},
                           "actuators": {"delay_steps": delay}, "initial": {"rotor_rad_s": list(INITIAL)}}, "t.toml")
    w = World(cfg, duration_s=0.0, seed=1, say=lambda s: None)
    w.start()
    return w


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_each_command_is_applied_delay_steps_later(delay):
    w = _world(delay)
    applied = []
    for k in range(8):
        w.command(ch.rotor_controls((10.0 + k, 10.0 + k, 10.0 + k)))
        applied.append(float(w.u[0]))
    expected = [INITIAL[0]] * delay + [10.0 + k for k in range(8 - delay)]
    np.testing.assert_allclose(applied, expected, rtol=0, atol=1e-4)


def test_a_delayed_run_is_the_undelayed_one_shifted():
    """Driven by the same commands, the delayed vehicle's rotors follow the undelayed ones a step behind."""
    w0, w1 = _world(0), _world(1)
    prev = None
    for k in range(50):
        c = ch.rotor_controls((7.0 + 0.1 * k,) * 3)
        for w in (w0, w1):
            w.readings()
            w.command(c)
        if prev is not None:
            np.testing.assert_allclose(w1.u[0:3], prev, atol=1e-12)
        prev = w0.u[0:3].copy()
        for w in (w0, w1):
            w.integrate()
            w.k += 1


def _not_a_step_count(x: float) -> bool:
    """A float that is not a whole number of steps in range (2.0 is taken as 2, as TOML readers may give it)."""
    return not (math.isfinite(x) and x.is_integer() and 0 <= x <= 1000)


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.one_of(st.integers(-10**6, -1), st.integers(1001, 10**6), st.floats().filter(_not_a_step_count),
                 st.text(max_size=5), st.booleans(), st.lists(st.integers(0, 3), max_size=2)))
def test_a_bad_delay_is_refused_naming_the_key_and_what_is_accepted(value):
    with pytest.raises(ConfigError) as e:
        simconfig.parse({"actuators": {"delay_steps": value}}, "bad.toml")
    assert e.value.key == "simulator.actuators.delay_steps"
    assert "an integer in [0 .. 1000]" in str(e.value) and "bad.toml" in str(e.value)


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.integers(0, 1000))
def test_every_delay_in_range_is_accepted(n):
    assert simconfig.parse({"actuators": {"delay_steps": n}}, "ok.toml").delay_steps == n
