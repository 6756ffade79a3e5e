"""The battery as the autopilot sees it (``autopilot/commander/battery.py``): levels from the declared thresholds, the
warning, the critical action (a land through the command path, once, only in the air), the pre-arm check; in a
real core; whatever a BATTERY_STATUS carries; and what the MAVLink link sends of it (SYS_STATUS,
BATTERY_STATUS, STATUSTEXT severities).

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.battery import UNKNOWN, BatteryMonitor, BatteryRecord, BatterySettings, describe, judge
from autopilot.links.mavlink_gcs import streams as gs
from autopilot.links.mavlink_gcs.link import BATTERY_SEVERITY
from autopilot.params import PARAMS, ParamStore
from autopilot.params.binding import BindError, bind
from protocols import hil
from protocols.kinds import BatteryLevel, FlightMode
from protocols.mavlink_link import LinkStats
from tests.unit.autopilot.test_core_commands import Vehicle

pytestmark = pytest.mark.unit

M = mavlink
S = BatterySettings(low=0.15, critical=0.07, action="land")
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
OK_STATE = M.MAV_BATTERY_CHARGE_STATE_OK


def reading(remaining, state=OK_STATE, volts=44.0):
    return hil.BatteryReading(volts, 20.0, 1.0, 1.6e5, remaining, state)


@pytest.mark.parametrize("remaining, level", [(1.0, "ok"), (0.16, "ok"), (0.15, "low"), (0.08, "low"),
                                              (0.07, "critical"), (0.0, "critical"), (None, "unknown")])
def test_the_level_is_the_threshold_at_or_above_the_remaining_charge(remaining, level):
    assert judge(reading(remaining), S) == level
    assert judge(reading(remaining, M.MAV_BATTERY_CHARGE_STATE_FAILED), S) == "empty"  # the pack has cut off


def test_a_threshold_of_zero_is_no_level():
    off = BatterySettings(low=0.0, critical=0.0, action="land")
    assert judge(reading(0.0), off) == "ok" and judge(reading(0.0), S._replace(critical=0.0)) == "low"
    assert judge(reading(0.0, M.MAV_BATTERY_CHARGE_STATE_FAILED), off) == "empty"  # the pack has still cut off


def test_the_words_fit_one_statustext():
    for level in BatteryLevel:
        text = describe(BatteryRecord(50.4, 25.0, 1.0, 45.0, 0.07, level))
        assert len(text) <= 50 and ("battery " + level.value) in text
    assert describe(BatteryRecord(44.12, 25.0, 1.0, 45.0, 0.15, BatteryLevel.LOW)) == \
        "battery low: 15 % remaining, 44.1 V"


class Submitted(list):
    def __call__(self, kind, source):
        self.append((kind, source))


class Monitor(BatteryMonitor):
    """The monitor as the core drives it: the critical action it returns is submitted."""

    def __init__(self, submit, say) -> None:
        super().__init__(say)
        self.submit = submit

    def update(self, *args):
        if (action := super().update(*args)) is not None:
            self.submit(action, source="battery")


def monitor():
    said, submitted = [], Submitted()
    return Monitor(submitted, said.append), said, submitted


def test_low_warns_and_critical_lands_once_in_the_air():
    m, said, submitted = monitor()
    for r in (0.5, 0.2, 0.15, 0.14, 0.07, 0.06, 0.05):
        m.update(reading(r), S, True, FlightMode.HOLD, 10.0)
    assert said == ["t=10.000 s battery ok: 50 % remaining, 44.0 V", "t=10.000 s battery low: 15 % remaining, 44.0 V",
                    "t=10.000 s battery critical: 7 % remaining, 44.0 V: landing"]
    assert submitted == [("land", "battery")]  # once, although the level stays critical
    assert m.arming_refusal() == "battery: critical (5 % remaining)"
    m.update(reading(0.5), S, True, FlightMode.HOLD, 11.0)  # a fresh pack (a new simulator session)
    assert m.level == "ok" and m.arming_refusal() is None
    m.update(reading(0.05), S, True, FlightMode.HOLD, 12.0)  # entered again: lands again
    assert submitted == [("land", "battery")] * 2


@pytest.mark.parametrize("armed, mode, action", [(False, FlightMode.HOLD, "land"), (True, FlightMode.IDLE, "land"),
                                                 (True, FlightMode.LAND, "land"), (True, FlightMode.HOLD, "warn")])
def test_critical_does_not_land_on_the_ground_nor_when_landing_nor_when_told_to_warn(armed, mode, action):
    m, said, submitted = monitor()
    m.update(reading(0.05), S._replace(action=action), armed, mode, -1.0)
    assert submitted == [] and said == ["before release: battery critical: 5 % remaining, 44.0 V"]


def test_critical_on_the_ground_lands_as_soon_as_the_vehicle_takes_off():
    m, _, submitted = monitor()
    m.update(reading(0.05), S, True, FlightMode.IDLE, 1.0)
    m.update(reading(0.05), S, True, FlightMode.TAKEOFF, 1.1)
    m.update(reading(0.05), S, True, FlightMode.HOLD, 1.2)  # the operator ended the landing: not again
    assert submitted == [("land", "battery")]


def test_empty_is_said_and_refuses_arming():
    m, said, _ = monitor()
    m.update(reading(0.0, M.MAV_BATTERY_CHARGE_STATE_FAILED), S, False, FlightMode.HOLD, 3.0)
    assert m.level == "empty" and said == ["t=3.000 s battery empty: the pack has cut off"]
    assert m.arming_refusal() == "battery: empty"


def test_a_critical_level_above_the_low_one_does_not_bind():
    store = ParamStore(PARAMS)
    values = store.as_dict() | {"BAT_CRIT_THR": 0.2, "BAT_LOW_THR": 0.1}
    with pytest.raises(BindError, match=r"the battery levels \(from BAT_LOW_THR, BAT_CRIT_THR\).*accepted: "
                                        r"BAT_CRIT_THR <= BAT_LOW_THR"):
        bind(values, rate_hz=1000.0)
    b = bind(store.as_dict(), rate_hz=1000.0).battery
    assert b == BatterySettings(low=0.15, critical=0.07, action="land")


def test_in_a_core_the_critical_level_lands_through_the_command_path_and_refuses_arming():
    v = Vehicle("truth")
    core = v.core
    assert core.status().armed and core.latest.battery == UNKNOWN
    core.on_battery(reading(0.5))
    v.step()
    assert core.latest.battery.battery_level == "ok" and core.status().battery.battery_remaining == 0.5
    assert core.state()[3] == "ok"
    core.on_battery(reading(0.06))
    v.step()  # the land is applied at this step boundary
    assert core.status().flight_mode == FlightMode.LAND and core.latest.battery.battery_level == "critical"
    t_s, source, kind, args, outcome = core.command_log[-1]
    assert (source, kind, outcome) == ("battery", "land", "ok")
    p = core.submit("disarm", force=True)
    v.step()
    assert p.error is None and not core.status().armed
    p = core.submit("arm")
    v.step()
    assert p.error == "arming refused: battery: critical (6 % remaining)"
    assert core.status().prearm_failure == "battery: critical (6 % remaining)"


def test_without_the_height_hold_the_landing_is_refused_and_said():
    v = Vehicle("truth")
    core = v.core
    p = core.submit("param_set", name="HGT_HOLD_EN", value=0)
    v.step()
    assert p.error is None
    core.on_battery(reading(0.05))
    v.step()
    assert core.command_log[-1][1:3] == ("battery", "land") and "height hold is off" in core.command_log[-1][-1]
    assert core.status().flight_mode == FlightMode.HOLD and core.status().armed


def _status(core, **battery):
    return core.status()._replace(battery=BatteryRecord(**{**UNKNOWN._asdict(), **battery}))


def test_sys_status_carries_the_battery_once_it_has_reported():
    core = Vehicle("truth").core
    st = _status(core)
    m = gs.sys_status(st, None, LinkStats())
    assert (m.voltage_battery, m.current_battery, m.battery_remaining) == (65535, -1, -1)  # not sent yet
    assert not m.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_BATTERY
    st = _status(core, battery_v=44.123, battery_a=25.06, battery_remaining=0.42, battery_level=BatteryLevel.OK)
    m = gs.sys_status(st, None, LinkStats())
    assert (m.voltage_battery, m.current_battery, m.battery_remaining) == (44123, 2506, 42)
    bit = M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert m.onboard_control_sensors_present & bit and m.onboard_control_sensors_enabled & bit
    assert m.onboard_control_sensors_health & bit
    st = _status(core, battery_v=40.0, battery_a=25.0, battery_remaining=0.05, battery_level=BatteryLevel.CRITICAL)
    assert not gs.sys_status(st, None, LinkStats()).onboard_control_sensors_health & bit


@pytest.mark.parametrize("level, state", [("ok", M.MAV_BATTERY_CHARGE_STATE_OK),
                                          ("low", M.MAV_BATTERY_CHARGE_STATE_LOW),
                                          ("critical", M.MAV_BATTERY_CHARGE_STATE_CRITICAL),
                                          ("empty", M.MAV_BATTERY_CHARGE_STATE_FAILED),
                                          ("unknown", M.MAV_BATTERY_CHARGE_STATE_UNDEFINED)])
def test_battery_status_to_the_ground_station_carries_the_autopilots_judgement(level, state):
    rec = BatteryRecord(44.1, 25.2, 1.25, 60.0, 0.42, BatteryLevel(level))
    m = gs.battery_status(rec)
    mav = M.MAVLink(None, 1, 1)
    r = hil.read_battery(M.MAVLink(None).decode(bytearray(m.pack(mav))))
    assert r.charge_state == state
    assert (r.voltage_v, r.current_a, r.consumed_ah, r.remaining) == (44.1, 25.2, 1.25, 0.42)
    assert r.energy_j == pytest.approx(60.0 * 3600.0, abs=100.0)
    # as MAVSDK reads it: the cells summed up to the first UINT16_MAX
    volts = 0.0
    for c in m.voltages:
        if c == 65535:
            break
        volts += c / 1000.0
    assert volts == pytest.approx(44.1)
    assert gs.battery_status(UNKNOWN) is None  # nothing to send before the pack has reported


def test_every_level_but_unknown_has_a_severity_that_rises_with_it():
    assert set(BATTERY_SEVERITY) == set(BatteryLevel) - {BatteryLevel.UNKNOWN}
    # MAV_SEVERITY: lower is more severe
    assert BATTERY_SEVERITY["ok"] > BATTERY_SEVERITY["low"] > BATTERY_SEVERITY["critical"] > BATTERY_SEVERITY["empty"]


def test_vtav_gcs_watch_shows_the_battery():
    from gcs.watch import render

    tel = {"t_s": 1.0, "battery_v": 44.12, "battery_a": 23.9, "battery_remaining": 0.873, "battery_level": "ok"}
    assert "battery      44.1 V  23.9 A  87 %  ok" in render(tel, None)
    assert any(line.startswith("battery") and line.endswith("%  -") for line in render({"t_s": 1.0}, None))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.integers(0, 65535), min_size=10, max_size=10), st.integers(-32768, 32767),
       st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1), st.integers(-128, 127), st.integers(0, 255),
       st.lists(st.integers(0, 65535), min_size=4, max_size=4), st.booleans(), st.sampled_from(list(FlightMode)))
def test_whatever_a_battery_status_carries_the_autopilot_judges_it_and_reports_it(
        cells, current, consumed, energy, remaining, state, ext, armed, mode):
    """The simulator link is input from outside: any field values are taken in, judged, and passed on in
    messages a ground station can decode, without an exception."""
    msg = M.MAVLink_battery_status_message(0, 1, 1, 32767, cells, current, consumed, energy, remaining, 0, state,
                                           ext, 0, 0)
    r = hil.read_battery(M.MAVLink(None).decode(bytearray(msg.pack(M.MAVLink(None, 1, 220)))))
    m, _, submitted = monitor()
    m.update(r, S, armed, mode, 1.0)
    assert m.level in set(BatteryLevel) and len(submitted) <= 1
    rec = m.record
    for x in (rec.battery_v, rec.battery_a, rec.battery_used_ah, rec.battery_used_wh, rec.battery_remaining):
        assert x is None or math.isfinite(x)
    out = gs.battery_status(rec)
    assert (out is None) == (rec.battery_v is None)
    mav = M.MAVLink(None, 1, 1)
    if out is not None:
        M.MAVLink(None).decode(bytearray(out.pack(mav)))  # a valid frame, whatever came in
    mv, ca, pct = gs.battery_fields(rec)
    assert 0 <= mv <= 65535 and -1 <= ca <= 32767 and -1 <= pct <= 100
