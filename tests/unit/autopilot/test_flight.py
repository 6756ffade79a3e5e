"""The flight room alone (autopilot/commander/flight.py): home and the local frame, the disarm rule, takeoff and
landing as moving height references, the thrust cut at touchdown, idle and the automatic disarm."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.commander.flight import DISARM_REFUSED, Flight, FlightSettings, thrust_ratio
from autopilot.commander.land_detector import LandDetectorSettings, LandedState
from protocols.kinds import FlightMode

pytestmark = pytest.mark.unit

DT = 0.01
SETTINGS = FlightSettings(LandDetectorSettings(), land_speed_m_s=1.0, takeoff_speed_m_s=2.0, takeoff_height_m=2.5,
                          cut_time_s=0.5)


class Said(list):
    def __call__(self, text: str) -> None:
        self.append(text)


def flight(home=(47.0, 8.0, 400.0), ground=True) -> tuple[Flight, Said]:
    said = Said()
    return Flight(SETTINGS, home, ground, say=said), said


def step(f: Flight, t: float, *, armed=True, h=0.0, vz=0.0, thrust=0.0, rates=(0.0, 0.0, 0.0)):
    return f.update(t, DT, armed=armed, height_m=h, vz_up_m_s=vz, thrust_ratio=thrust, rates=rates)


def on_ground(f: Flight, seconds: float = 2.0, armed: bool = False, t0: float = 0.0) -> float:
    t = t0
    for _ in range(int(seconds / DT)):
        step(f, t, armed=armed)
        t += DT
    return t


def test_home_given_or_the_first_fix():
    f, said = flight()
    n, e, d = f.local_ned(47.0, 8.0, 410.0)
    assert abs(n) < 1e-9 and abs(e) < 1e-9 and d == pytest.approx(-10.0)  # 10 m above the ground
    g, said = flight(home=None)
    assert g.local_ned(47.0, 8.0, 410.0) == pytest.approx((0.0, 0.0, 0.0))
    assert g.home == (47.0, 8.0, 410.0) and "first fix" in said[0]
    n, _, d = g.local_ned(47.0 + 1e-5, 8.0, 408.0)
    assert n == pytest.approx(1.11, abs=0.01) and d == pytest.approx(2.0)


def test_thrust_ratio_is_collective_thrust_over_hover():
    assert thrust_ratio((5.0, 5.0, 5.0), (5.0, 5.0, 5.0)) == pytest.approx(1.0)
    assert thrust_ratio((0.0, 0.0, 0.0), (5.0, 5.0, 5.0)) == 0.0
    assert thrust_ratio((-3.0, 5.0, 5.0), (5.0, 5.0, 5.0)) == pytest.approx(2 / 3)  # a reversed rotor: none


def test_a_plain_disarm_is_refused_unless_landed_and_a_forced_one_is_said():
    f, said = flight()
    assert f.disarm_refusal(False) is None  # nothing known yet
    step(f, 0.0, armed=True, h=10.0, thrust=1.0)
    assert f.landed_state == LandedState.IN_AIR
    assert f.disarm_refusal(False) == DISARM_REFUSED
    assert f.disarm_refusal(True) is None and "forced disarm in the air" in said[-1]
    g, _ = flight()
    on_ground(g)
    assert g.landed and g.disarm_refusal(False) is None


def test_takeoff_is_refused_with_the_reason_unless_armed_idle_on_the_ground_with_the_height_hold():
    f, _ = flight()
    on_ground(f)
    assert "not armed" in f.takeoff(3.0, armed=False, height_hold=True, height_now=0.0)
    f.on_armed()
    assert f.mode == FlightMode.IDLE
    assert "HGT_HOLD_EN" in f.takeoff(3.0, armed=True, height_hold=False, height_now=0.0)
    for bad in (0.0, -1.0, math.nan, math.inf):
        assert "accepted" in f.takeoff(bad, armed=True, height_hold=True, height_now=0.0)
    assert f.mode == FlightMode.IDLE  # nothing changed by the refusals
    assert f.takeoff(None, armed=True, height_hold=True, height_now=0.0) is None
    assert f.mode == FlightMode.TAKEOFF
    assert "already in the air" in f.takeoff(3.0, armed=True, height_hold=True, height_now=0.0)


def test_takeoff_ramps_the_reference_at_its_speed_and_then_holds():
    f, said = flight()
    t = on_ground(f)
    f.on_armed()
    f.takeoff(None, armed=True, height_hold=True, height_now=0.0)
    refs = []
    h = 0.0
    for _ in range(300):
        nav = step(f, t, h=h, vz=1.0, thrust=1.0)
        t += DT
        if f.mode != FlightMode.TAKEOFF:
            break
        refs.append(nav.ref_height_m)
        assert nav.thrust_scale == 1.0 and not nav.level
        h = min(nav.ref_height_m, 2.5)  # a vehicle that follows its reference
    assert refs[0] == pytest.approx(2.0 * DT) and refs[1] - refs[0] == pytest.approx(2.0 * DT)  # 2 m/s
    assert max(refs) < 2.5 and nav.ref_height_m == 2.5  # up to the target, then held there
    assert f.mode == FlightMode.HOLD and "takeoff done" in said[-1]


def test_landing_descends_cuts_the_thrust_at_touchdown_idles_and_disarms_after_the_delay():
    f, said = flight()
    step(f, 0.0, h=3.0, thrust=1.0)  # flying at 3 m
    assert f.land(armed=True, height_hold=True, height_now=3.0, ref_height_m=3.0) is None
    t, h = DT, 3.0
    nav = step(f, t, h=h, vz=-1.0, thrust=1.0)
    assert nav.level and nav.ref_height_m == pytest.approx(3.0 - 1.0 * DT)  # 1 m/s down, level
    scales = []
    for _ in range(1000):  # down at 1 m/s to the ground, then sitting on it at hover thrust
        t += DT
        h = max(0.0, h - 1.0 * DT)
        nav = step(f, t, h=h, vz=-1.0 if h > 0 else 0.0, thrust=nav.thrust_scale ** 2)
        scales.append(nav.thrust_scale)
        if f.mode == FlightMode.IDLE:
            break
    assert f.mode == FlightMode.IDLE and f.landed and "landed: rotors at idle" in said[-1]
    t_idle = t
    cut = [s for s in scales if s < 1.0]
    assert cut[0] == pytest.approx(1.0 - DT / 0.5) and cut[-1] == 0.0  # cut over NAV_CUT_TIME
    disarm_at = None
    for _ in range(400):
        t += DT
        nav = step(f, t)
        assert nav.thrust_scale == 0.0
        if nav.disarm:
            disarm_at = t
            break
    # COM_DISARM_LAND (2 s by default) after landed, which came with idle
    assert disarm_at is not None and disarm_at - t_idle == pytest.approx(2.0, abs=2 * DT)


def test_pressed_into_the_ground_in_hold_the_vehicle_is_landed_idles_and_disarms():
    """The height hold pushing down hard (its v_z at or below press_v_z) on a vehicle that sits on the ground:
    landed, rotors at idle, disarmed after COM_DISARM_LAND, as after a landing. The same without the push: in the
    air, in hold, for as long as it lasts."""
    trim = (5.0, 5.0, 5.0)
    pushed = (5.0 * math.sqrt(0.72),) * 3  # the thrust the push leaves: 0.72 of hover
    settings = SETTINGS._replace(press_v_z=-1.0)
    for v_z, pressed in ((-0.5, False), (-1.5, True)):
        f, said = flight()
        f.step(0.0, DT, settings, trim, armed=True, height_m=5.0, vz_up_m_s=0.0, rates=(0.0, 0.0, 0.0),
               last_cmd=trim)  # flying, in hold
        t = DT
        for _ in range(300):
            nav = f.step(t, DT, settings, trim, armed=True, height_m=0.0, vz_up_m_s=0.0, rates=(0.0, 0.0, 0.0),
                         last_cmd=pushed, v_z=v_z)
            t += DT
            if f.mode == FlightMode.IDLE:
                break
        if not pressed:
            assert f.mode == FlightMode.HOLD and f.landed_state == LandedState.IN_AIR
            continue
        assert f.mode == FlightMode.IDLE and nav.thrust_scale == 0.0 and nav.level
        assert "pressed into the ground at 0.00 m: landed, rotors at idle" in said[-1]
        t_idle = t
        for _ in range(400):
            nav = step(f, t)
            t += DT
            if nav.disarm:
                break
        assert nav.disarm and t - t_idle == pytest.approx(2.0, abs=3 * DT), "COM_DISARM_LAND after landed"


def test_a_touchdown_that_was_not_one_gives_the_thrust_back():
    f, _ = flight()
    step(f, 0.0, h=1.0, thrust=1.0)
    f.land(armed=True, height_hold=True, height_now=1.0, ref_height_m=None)
    t = 0.0
    for _ in range(40):  # low and still while descending: ground contact, the cut begins
        t += DT
        nav = step(f, t, h=0.5, vz=0.0, thrust=1.0)
    assert nav.thrust_scale < 1.0
    low = nav.thrust_scale
    for _ in range(10):  # falling: in the air at once, the thrust comes back
        t += DT
        nav = step(f, t, h=0.4, vz=-1.5, thrust=low ** 2)
    assert nav.thrust_scale > low and f.landed_state == LandedState.IN_AIR


def test_an_operator_height_setpoint_ends_a_takeoff_or_landing():
    f, _ = flight()
    step(f, 0.0, h=5.0, thrust=1.0)
    f.land(armed=True, height_hold=True, height_now=5.0, ref_height_m=5.0)
    f.hold()
    assert f.mode == FlightMode.HOLD
    assert step(f, DT, h=5.0, thrust=1.0).ref_height_m is None  # the operator's reference again


def test_without_ground_the_vehicle_is_never_landed():
    f, _ = flight(ground=False)
    for i in range(300):
        step(f, i * DT, armed=i > 100)
    assert f.landed_state == LandedState.IN_AIR and f.disarm_refusal(False) == DISARM_REFUSED


def test_a_vehicle_armed_while_the_simulator_holds_it_is_never_idled():
    """Held still and low looks landed; released, it would fall if its rotors idled."""
    f, _ = flight()
    on_ground(f)
    assert f.landed
    f.on_armed(held=True)
    assert f.mode == FlightMode.HOLD
    assert step(f, 3.0, h=1.5, thrust=1.0).thrust_scale == 1.0
    g, _ = flight()
    on_ground(g)
    g.on_armed(held=False)
    assert g.mode == FlightMode.IDLE  # released on the ground: idle until a takeoff


def test_at_rest_only_when_landed_with_the_rotors_stopped():
    """What the core tells the estimator: standing still on the ground (zero velocity and rate, gravity)."""
    f, _ = flight()
    step(f, 0.0, armed=True, h=10.0, thrust=1.0)
    assert not f.at_rest((0.0, 0.0, 0.0))  # in the air, even with the rotors stopped (a forced disarm)
    g, _ = flight()
    on_ground(g)
    assert g.at_rest((0.0, 0.0, 0.0))
    assert not g.at_rest((0.0, 1e-3, 0.0))  # a rotor turning: no longer still


def test_armed_on_the_ground_without_a_takeoff_it_disarms_after_com_disarm_prflt():
    f, said = flight()
    on_ground(f)
    f.on_armed()
    assert f.mode == FlightMode.IDLE
    t = 2.0
    while t < 2.0 + SETTINGS.preflight_disarm_s - 2 * DT:
        assert not step(f, t).disarm
        t += DT
    nav = step(f, 2.0 + SETTINGS.preflight_disarm_s + DT)
    assert nav.disarm and f.disarm_reason == "no takeoff within COM_DISARM_PRFLT = 10 s of arming"
    g, _ = flight()  # 0: never
    g.configure(SETTINGS._replace(preflight_disarm_s=0.0))
    on_ground(g)
    g.on_armed()
    assert not any(step(g, 2.0 + i * 0.5).disarm for i in range(100))


_omega = st.one_of(st.floats(-3000.0, 3000.0), st.floats(allow_nan=True, allow_infinity=True))


@settings(max_examples=int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 200)), deadline=None)
@given(cmd=st.tuples(_omega, _omega, _omega), trim=st.tuples(_omega, _omega, _omega))
def test_thrust_ratio_is_the_sum_it_writes_out(cmd, trim):
    """Written out for the step's path, the ratio is the same number as the sums it stands for, to the bit."""
    def outcome(f):
        try:
            return f()
        except ArithmeticError as e:  # a square beyond the floats overflows in both
            return type(e)

    want = outcome(lambda: sum(max(c, 0.0) ** 2 for c in cmd) / max(sum(w * w for w in trim), 1e-9))
    got = outcome(lambda: thrust_ratio(cmd, trim))
    assert got == want or (math.isnan(got) and math.isnan(want))
