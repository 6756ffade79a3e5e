"""Setpoints and takeoffs checked against the vehicle's envelope in the one place commands are validated
(``commander/commands.py``), so the zenoh and the MAVLink interfaces refuse the same, with the reason: a height
below the ground under home or above the ceiling ``NAV_HGT_MAX``, a tilt beyond the attitude limit (the
setpoint bound, and ``FS_ATT_MAX`` while the attitude failsafe is on), a takeoff height out of range. And the
land detector takes a vehicle that the height hold presses into the ground as landed: in process, a core
standing on the ground with its hold pushing down lands, idles and disarms.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.commander.commands import CommandError, shown, validate
from autopilot.params import BY_NAME, PARAMS, ParamStore
from protocols.channels import SETPOINT_MAX_TILT_RAD
from protocols.kinds import FlightMode

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
HEIGHTS = st.one_of(st.floats(-1e4, 1e4, allow_nan=False), st.sampled_from([0.0, -0.0, 1e-9, -1e-9, 120.0]))
CEILINGS = st.floats(BY_NAME["NAV_HGT_MAX"].min, BY_NAME["NAV_HGT_MAX"].max)


def store(**values) -> ParamStore:
    s = ParamStore(PARAMS)
    for name, v in values.items():
        s.set(name, v)
    return s


def refusal(kind: str, a: dict, params: ParamStore, height_hold: bool = True) -> str | None:
    try:
        validate(kind, a, params, height_hold)
    except CommandError as e:
        assert e.kind == CommandError.VALUE  # not as asked: the same request stays refused
        return str(e)
    return None


def test_the_ceiling_is_a_declared_parameter():
    d = BY_NAME["NAV_HGT_MAX"]
    assert (d.type, d.unit, d.default) == ("float", "m", 120.0) and d.min > 0
    assert "ceiling" in d.description.lower()


@settings(max_examples=EXAMPLES, deadline=None)
@given(h=HEIGHTS, ceiling=CEILINGS)
def test_a_height_setpoint_is_accepted_between_the_ground_and_the_ceiling(h, ceiling):
    why = refusal("setpoint", {"height_m": h}, store(NAV_HGT_MAX=ceiling))
    if 0.0 < h <= ceiling:
        assert why is None
    elif h <= 0.0:
        assert why.startswith(f"setpoint height_m = {shown(h)} m refused: at or below the ground under home"), why
        assert f"accepted: 0 < height_m <= NAV_HGT_MAX = {shown(ceiling)} m" in why and "vtav gcs land" in why
    else:
        assert why == (f"setpoint height_m = {shown(h)} m refused: above the ceiling NAV_HGT_MAX = {shown(ceiling)} m; "
                       f"accepted: 0 < height_m <= {shown(ceiling)} m")


@settings(max_examples=EXAMPLES, deadline=None)
@given(angle=st.floats(-2.0, 2.0, allow_nan=False), att_max=st.floats(0.01, 2.0), on=st.booleans(),
       key=st.sampled_from(["roll_rad", "pitch_rad"]))
def test_a_tilt_is_accepted_within_the_setpoint_bound_and_below_the_attitude_limit(angle, att_max, on, key):
    why = refusal("setpoint", {key: angle}, store(FS_ATT_MAX=att_max, FS_ATT_EN=int(on)))
    if abs(angle) > SETPOINT_MAX_TILT_RAD:
        assert why == (f"setpoint {key} = {angle!r} is not accepted; accepted: a number within "
                       f"+-{SETPOINT_MAX_TILT_RAD} rad")
    elif on and abs(angle) >= att_max:
        assert why == (f"setpoint {key} = {shown(angle)} rad refused: beyond the attitude limit, the attitude "
                       f"failsafe trips at FS_ATT_MAX = {shown(att_max)} rad; accepted: |{key}| < {shown(att_max)} rad")
    else:
        assert why is None


@settings(max_examples=EXAMPLES, deadline=None)
@given(h=st.one_of(st.none(), HEIGHTS), ceiling=CEILINGS,
       default=st.floats(BY_NAME["NAV_TKO_HGT"].min, BY_NAME["NAV_TKO_HGT"].max))
def test_a_takeoff_height_is_accepted_above_home_up_to_the_ceiling(h, ceiling, default):
    why = refusal("takeoff", {} if h is None else {"height_m": h}, store(NAV_HGT_MAX=ceiling, NAV_TKO_HGT=default))
    target = default if h is None else h
    if 0.0 < target <= ceiling:
        assert why is None
    elif h is None:
        assert why == (f"takeoff refused: its height NAV_TKO_HGT = {shown(default)} m is above the ceiling "
                       f"NAV_HGT_MAX = {shown(ceiling)} m; give a height, or lower NAV_TKO_HGT")
    elif h <= 0.0:
        assert why == (f"takeoff height_m = {shown(h)} m refused: not above home; accepted: 0 < height_m <= "
                       f"NAV_HGT_MAX = {shown(ceiling)} m")
    else:
        assert why == (f"takeoff height_m = {shown(h)} m refused: above the ceiling NAV_HGT_MAX = {shown(ceiling)} m; "
                       f"accepted: 0 < height_m <= {shown(ceiling)} m")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "3", True, None])
def test_what_is_not_a_number_is_refused_as_before(bad):
    if bad is not None:
        assert "is not accepted" in refusal("setpoint", {"height_m": bad}, store())
        assert "is not accepted" in refusal("takeoff", {"height_m": bad}, store())
    assert "height hold is off" in refusal("setpoint", {"height_m": 5.0}, store(), height_hold=False)


def test_the_core_refuses_an_envelope_breach_at_once_and_keeps_flying_its_old_reference():
    from tests.unit.autopilot.test_core_commands import Vehicle

    v = Vehicle("truth")
    core = v.core
    core.params.set("HGT_HOLD_EN", 1)
    v.step()
    p = core.submit("setpoint", source="test", height_m=3.0)
    v.step()
    assert p.result["height_m"] == 3.0
    before = core.latest.ref_height_m
    for args in ({"height_m": -5.0}, {"height_m": 1e4}, {"roll_rad": 0.75, "height_m": 2.0}):
        core.params.set("FS_ATT_MAX", 0.7)
        p = core.submit("setpoint", source="test", **args)
        assert p.done.is_set() and p.error and p.refusal == CommandError.VALUE, args  # refused on arrival
        v.step()
        assert core.latest.ref_height_m == before and core.flight.refs.roll == 0.0, args  # nothing of it applied
    p = core.submit("takeoff", source="test", height_m=500.0)
    assert p.done.is_set() and "above the ceiling NAV_HGT_MAX = 120 m" in p.error


def test_a_core_pressed_into_the_ground_by_its_height_hold_lands_idles_and_disarms():
    """In process, the real estimator on a vehicle standing on the ground (test_core_ground.py): after
    a takeoff that does not leave the ground, a height reference below it (as the old acknowledgement of
    ``setpoint --height-m -5`` set) makes the hold push down with its full authority; the vehicle, not moving,
    is taken as landed, idles and disarms after COM_DISARM_LAND."""
    from tests.unit.autopilot.test_core_ground import Grounded

    v = Grounded()
    core = v.core
    core.submit("arm", source="test")
    v.run(0.05)
    assert core.commander.armed
    core.submit("takeoff", source="test", height_m=2.0)
    v.run(0.5)  # spun up: in the air for the detector (the stand-in vehicle does not climb)
    assert core.flight.mode == FlightMode.TAKEOFF and core.flight.detector.flown
    core.flight.refs.height_m = -5.0  # what a height setpoint below the ground left before it was refused
    core.flight.hold()
    said = []
    core.flight.say = said.append
    for _ in range(30):
        v.run(0.1)
        if core.flight.mode == FlightMode.IDLE:
            break
    assert core.flight.mode == FlightMode.IDLE and core.flight.landed, core.flight.status()
    assert any("pressed into the ground" in t for t in said), said
    v.run(2.2)
    assert not core.commander.armed  # COM_DISARM_LAND (2 s) after landed
