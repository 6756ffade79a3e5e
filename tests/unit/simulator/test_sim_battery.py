"""The simulator's battery alone (``simulator/battery.py``) and in its world: the cell's voltage curve, the power
of the rotors from momentum theory, the voltage under load, an overload, an empty pack that cuts the rotors (and
nothing before it), the ``[simulator.battery]`` table and its refusals, and BATTERY_STATUS on the wire.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from protocols import channels as ch
from protocols import hil
from simulator import config as simconfig
from simulator.battery import OCV_CURVE, Battery, BatteryConfig, air_density, cell_ocv, power_coefficient
from simulator.models import VehicleParams
from simulator.sensors import isa
from simulator.vehicle import VEL
from simulator.world import World

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
RHO = air_density(*isa(0.0))
TRIM = math.sqrt(4.5 * 9.81 / 1.5)


def test_the_cell_voltage_rises_with_the_charge_and_is_clipped_at_the_ends():
    charges = np.linspace(0.0, 1.0, 101)
    v = [cell_ocv(c) for c in charges]
    assert all(b > a for a, b in zip(v, v[1:], strict=False))
    assert cell_ocv(1.0) == 4.2 and cell_ocv(0.0) == 3.3
    assert cell_ocv(1.5) == 4.2 and cell_ocv(-0.5) == 3.3
    for c, volts in OCV_CURVE:  # the table's points are on the curve
        assert cell_ocv(c) == pytest.approx(volts)


def test_the_power_is_momentum_theory_on_each_fans_thrust():
    cfg = BatteryConfig()
    b = Battery(cfg, RHO, (0.5, 0.6, 0.3))
    omega = (5.0, 6.0, 7.0)
    ideal = sum((a * w * w) ** 1.5 / math.sqrt(2.0 * RHO * cfg.rotor_area_m2) for a, w in zip((0.5, 0.6, 0.3), omega,
                                                                                             strict=True))
    expected = ideal / (cfg.figure_of_merit * cfg.drive_efficiency) + cfg.avionics_w
    assert b.power_w(omega) == pytest.approx(expected, rel=1e-12)
    assert b.power_w((0.0, 0.0, 0.0)) == cfg.avionics_w  # rotors stopped: the avionics alone
    assert power_coefficient(cfg, RHO) == pytest.approx(1.0 / (0.7 * 0.8 * math.sqrt(2 * RHO * 0.0314)))


def test_the_voltage_sags_under_the_load_and_the_charge_goes():
    cfg = BatteryConfig(cells=6, capacity_ah=5.0, resistance_ohm=0.05)
    b = Battery(cfg, RHO, (0.5, 0.5, 0.5))
    voc = b.open_circuit_v()
    assert voc == pytest.approx(6 * 4.2)
    assert not b.draw(500.0, 1.0, 0.0)
    assert b.voltage_v == pytest.approx(voc - b.current_a * 0.05)
    assert b.voltage_v * b.current_a == pytest.approx(500.0)  # it delivers the power asked for
    assert b.charge == pytest.approx(1.0 - b.current_a / (5.0 * 3600.0))
    assert b.energy_j == pytest.approx(500.0)
    assert b.state().consumed_ah == pytest.approx(b.current_a / 3600.0)


def test_a_pack_asked_for_more_than_it_can_give_sits_at_its_maximum_power_point():
    b = Battery(BatteryConfig(cells=1, capacity_ah=1.0, resistance_ohm=1.0), RHO, (0.5, 0.5, 0.5))
    voc = b.open_circuit_v()
    b.draw(10 * voc * voc, 0.01, 0.0)  # far beyond voc^2 / 4R
    assert b.current_a == pytest.approx(voc / 2.0) and b.voltage_v == pytest.approx(voc / 2.0)
    assert b.overload_steps == 1


def test_an_empty_pack_cuts_off_once_and_stays_off():
    b = Battery(BatteryConfig(capacity_ah=0.001), RHO, (0.5, 0.5, 0.5))
    t, cut = 0.0, []
    while t < 10.0:
        if b.draw(1000.0, 0.01, t):
            cut.append(t)
        t += 0.01
    assert len(cut) == 1 and b.empty and b.charge == 0.0 and b.current_a == 0.0
    assert b.summary()["empty_at_s"] == cut[0]
    assert b.voltage_v == pytest.approx(12 * 3.3)  # at rest, unloaded
    assert not b.draw(1000.0, 0.01, t) and b.energy_j == pytest.approx(b.summary()["energy_wh"] * 3600.0)


def test_the_default_pack_hovers_the_paper_vehicle_for_hours():
    vp = VehicleParams()
    b = Battery(BatteryConfig(), RHO, vp.alpha)
    hover = b.power_w((vp.trim_rad_s,) * 3)
    assert 900.0 < hover < 1400.0  # about 1.1 kW
    t = 0.0
    while not b.draw(hover, 10.0, t):
        t += 10.0
    assert t > 1.5 * 3600.0  # far longer than any scenario


def _world(**battery) -> World:
    cfg = simconfig.parse({"hold_s": 0.0, "start_altitude_m": 100.0, "sensors": {"noise": False},
                           "battery": battery}, "test.toml")
    w = World(cfg, duration_s=0.0, seed=1, say=lambda s: None)
    w.start()
    return w


def _fly(w: World, steps: int) -> None:
    controls = ch.rotor_controls((TRIM, TRIM, TRIM))
    for _ in range(steps):
        w.readings()
        w.command(controls)
        w.integrate()
        w.k += 1


def test_the_battery_does_not_touch_the_physics_until_it_is_empty_and_then_the_rotors_stop():
    small, big = _world(capacity_ah=0.01), _world()  # 0.01 Ah: empty after about a second at hover
    for _ in range(2000):
        _fly(small, 1)
        _fly(big, 1)
        if small.battery.empty:
            break
        np.testing.assert_array_equal(small.x, big.x)  # the same run, step for step, while there is charge
    assert small.battery.empty and not big.battery.empty
    cut_at = small.run_time_s()
    assert 0.5 < cut_at < 3.0
    _fly(small, 500)
    assert small.u[0] == small.u[1] == small.u[2] == 0.0  # a command arrives and nothing reaches the rotors
    assert small.x[VEL + 2] < -4.0  # falling: 0.5 s at about g
    assert small.battery.summary()["empty_at_s"] == pytest.approx(cut_at - small.dt, abs=1.5 * small.dt)


def test_battery_status_rides_in_the_datagram_at_its_rate():
    w = _world(rate_hz=10.0)
    assert w.battery_div == 100
    got = []
    for k in range(301):
        w.k = k
        got.append(w.readings().battery is not None)
    assert [k for k, sent in enumerate(got) if sent] == [0, 100, 200, 300]


def test_the_battery_table_parses_and_says_what_it_refuses():
    c = simconfig.parse({"battery": {"cells": 6, "capacity_ah": 2.2, "resistance_ohm": 0.0, "rate_hz": 5}}, "t.toml")
    assert (c.battery.cells, c.battery.capacity_ah, c.battery.resistance_ohm, c.battery.rate_hz) == (6, 2.2, 0.0, 5.0)
    assert simconfig.parse({}, "t.toml").battery == BatteryConfig()
    for table, key, accepted in (
            ({"cells": 2.5}, "cells", "an integer in [1 .. 30]"),
            ({"capacity_ah": 0}, "capacity_ah", "a number in (0 .. 100000]"),
            ({"initial_charge": 1.2}, "initial_charge", "a number in (0 .. 1]"),
            ({"resistance_ohm": "low"}, "resistance_ohm", "a number in [0 .. 100]"),
            ({"figure_of_merit": 0.01}, "figure_of_merit", "a number in [0.1 .. 1]"),
            ({"capacity": 5}, "capacity", "did you mean 'capacity_ah'?"),
            ({"rate_hz": 7}, "rate_hz", "a whole divisor of sensor_rate_hz = 1000")):
        with pytest.raises(simconfig.ConfigError) as e:
            simconfig.parse({"battery": table}, "bad.toml")
        assert str(e.value).startswith(f"bad.toml: simulator.battery.{key} = ") and accepted in str(e.value), e.value
    with pytest.raises(simconfig.ConfigError, match="simulator.battery = 3 is not valid; accepted: a table"):
        simconfig.parse({"battery": 3}, "bad.toml")


KEYS = {"cells": (1, 30, True), "capacity_ah": (0.0, 1e5, False), "resistance_ohm": (0.0, 100.0, False),
        "initial_charge": (0.0, 1.0, False), "rotor_area_m2": (1e-4, 100.0, False),
        "figure_of_merit": (0.1, 1.0, False), "drive_efficiency": (0.1, 1.0, False), "avionics_w": (0.0, 1e5, False)}
OPEN_BELOW = {"capacity_ah", "initial_charge"}
ANY = st.one_of(st.integers(-10, 200), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                st.text(max_size=3), st.none(), st.lists(st.integers(), max_size=2))


@SETTINGS
@given(st.dictionaries(st.sampled_from(sorted(KEYS)), ANY, max_size=4))
def test_any_battery_table_is_taken_as_it_says_or_refused_by_its_key(table):
    ok = True
    for k, v in table.items():
        lo, hi, integer = KEYS[k]
        good = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
        good = good and not (integer and not float(v).is_integer()) and not (k in OPEN_BELOW and v == lo)
        ok = ok and good
    try:
        c = simconfig.parse({"battery": table}, "h.toml")
    except simconfig.ConfigError as e:
        assert not ok, (table, e)
        assert e.key.startswith("simulator.battery.") and e.key.split(".")[-1] in table and "accepted:" in str(e)
        return
    assert ok, table
    for k, v in table.items():
        assert getattr(c.battery, k) == v
    b = Battery(c.battery, RHO, (0.5, 0.5, 0.5))  # and a pack made of it works
    b.draw(b.power_w((TRIM,) * 3), 0.001, 0.0)
    assert math.isfinite(b.voltage_v) and 0.0 <= b.charge <= 1.0


def _wire(msg):
    mav = mavlink.MAVLink(None, 1, 220)
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


@SETTINGS
@given(st.floats(0.0, 130.0), st.one_of(st.none(), st.floats(0.0, 300.0)), st.one_of(st.none(), st.floats(0.0, 1e4)),
       st.one_of(st.none(), st.floats(0.0, 1e8)), st.one_of(st.none(), st.floats(0.0, 1.0)), st.booleans())
def test_battery_status_reads_back_as_it_was_sent(volts, amps, ah, joules, remaining, empty):
    clamp = hil.ClampCounter()
    r = hil.read_battery(_wire(hil.battery_status(volts, amps, ah, joules, remaining, clamp, empty=empty)))
    assert r.voltage_v == pytest.approx(volts, abs=1e-3)
    for got, sent, unit in ((r.current_a, amps, 0.01), (r.consumed_ah, ah, 1e-3), (r.energy_j, joules, 100.0),
                            (r.remaining, remaining, 0.01)):
        assert (got is None) == (sent is None)
        if sent is not None:
            assert got == pytest.approx(sent, abs=unit / 2 + 1e-9)
    assert r.charge_state == (mavlink.MAV_BATTERY_CHARGE_STATE_FAILED if empty else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
    assert clamp.fields == 0  # nothing in these ranges needs a clamp


def test_a_pack_above_65_v_spills_into_the_second_cell_as_the_message_asks():
    m = _wire(hil.battery_status(100.0, 1.0, 0.0, 0.0, 0.5, hil.ClampCounter()))
    assert m.voltages[0] == 65534 and m.voltages[1] == 100000 - 65534 and m.voltages[2] == 65535
    assert hil.read_battery(m).voltage_v == pytest.approx(100.0)
