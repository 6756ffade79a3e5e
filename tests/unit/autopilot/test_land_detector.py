"""Unit tests of the land detector: synthetic trajectories (on the ground, hover, landing, takeoff, the
paper's free fall), each threshold's edge, and a property test over random input sequences."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.commander.land_detector import (
    DetectorState,
    LandDetector,
    LandDetectorSettings,
    LandedState,
)

pytestmark = pytest.mark.unit

DEFAULTS = LandDetectorSettings()
DT = 0.01  # s
G = 9.81
GROUND = dict(armed=True, vz_up_m_s=0.0, height_m=0.0, thrust_ratio=0.0, rates_rad_s=(0.0, 0.0, 0.0),
              free_fall=False)
HOVER = dict(GROUND, height_m=10.0, thrust_ratio=1.0)
EPS = 1e-3


def t_of(k: int) -> float:
    return k * DT


def run(det: LandDetector, inputs, k0: int = 0) -> list[tuple[float, DetectorState, LandedState, bool]]:
    """Feed ``inputs`` (kwargs dicts, one per step of DT from step ``k0``): (t, state, reported, disarm_due)."""
    out = []
    for i, kw in enumerate(inputs):
        t = t_of(k0 + i)
        reported = det.update(t, **kw)
        out.append((t, det.state, reported, det.disarm_due))
    return out


def first_time(trace, state: DetectorState) -> float | None:
    return next((t for t, s, *_ in trace if s == state), None)


def touch_down(det: LandDetector, **ground) -> list:
    """In the air at first (descending at 0.5 m/s), then on the ground with ``ground`` for 3 s from t = 0.1 s."""
    return run(det, [dict(GROUND, vz_up_m_s=-0.5, height_m=0.5, thrust_ratio=0.95)] * 10
               + [dict(GROUND, **ground)] * 300)


# --- trajectories -------------------------------------------------------------------------------------


def test_nothing_before_the_first_update():
    det = LandDetector()
    assert det.landed_state == LandedState.UNDEFINED and det.state is None and not det.disarm_due


def test_sitting_disarmed_on_the_ground_is_landed_at_once():
    det = LandDetector()
    trace = run(det, [dict(GROUND, armed=False, vz_up_m_s=0.02 * (-1) ** k) for k in range(200)])
    assert all(s == DetectorState.LANDED and r == LandedState.ON_GROUND for _, s, r, _ in trace)
    assert not det.disarm_due  # disarmed already


def test_disarming_after_a_flight_is_landed_at_once_when_not_moving():
    det = LandDetector()
    run(det, [HOVER] * 50)
    assert det.state == DetectorState.IN_AIR
    # disarmed below the height limit and still: landed at once (thrust is not looked at)
    assert det.update(0.6, **dict(GROUND, armed=False, height_m=1.5, thrust_ratio=0.9)) == LandedState.ON_GROUND
    # disarmed and falling is in the air
    assert det.update(0.61, **dict(GROUND, armed=False, vz_up_m_s=-3.0)) == LandedState.IN_AIR


@pytest.mark.parametrize("height_m", [10.0, None])
def test_hovering_at_hover_thrust_is_in_the_air(height_m):
    det = LandDetector()
    trace = run(det, [dict(HOVER, height_m=height_m, vz_up_m_s=0.05 * math.sin(k / 7),
                           thrust_ratio=1.0 + 0.05 * math.sin(k / 3),
                           rates_rad_s=(0.01, -0.01, 0.0)) for k in range(1000)])
    assert all(s == DetectorState.IN_AIR and r == LandedState.IN_AIR for _, s, r, _ in trace)


def test_landing_passes_ground_contact_then_maybe_landed_then_landed():
    """Descent at 0.5 m/s, touchdown at t = 5 s; the thrust is cut to 0.2 of hover at 5.5 s, to 0.05 at 6 s."""
    det = LandDetector()
    inputs = []
    for k in range(1000):
        t = t_of(k)
        if t < 5.0:
            inputs.append(dict(GROUND, vz_up_m_s=-0.5, height_m=2.5 - 0.5 * t, thrust_ratio=0.97))
        else:
            inputs.append(dict(GROUND, thrust_ratio=0.97 if t < 5.5 else 0.2 if t < 6.0 else 0.05))
    trace = run(det, inputs)
    assert all(s == DetectorState.IN_AIR for t, s, *_ in trace if t < 5.5 + 0.3 - DT / 2)
    assert first_time(trace, DetectorState.GROUND_CONTACT) == pytest.approx(5.5 + DEFAULTS.ground_contact_s)
    assert first_time(trace, DetectorState.MAYBE_LANDED) == pytest.approx(6.0 + DEFAULTS.maybe_landed_s)
    landed_at = first_time(trace, DetectorState.LANDED)
    assert landed_at == pytest.approx(6.0 + DEFAULTS.maybe_landed_s + DEFAULTS.landed_s)
    reported = {s: {r for _, s2, r, _ in trace if s2 == s} for s in DetectorState}
    assert reported[DetectorState.GROUND_CONTACT] == reported[DetectorState.MAYBE_LANDED] == {LandedState.LANDING}
    assert reported[DetectorState.LANDED] == {LandedState.ON_GROUND}
    assert all(s == DetectorState.LANDED for t, s, *_ in trace if t >= landed_at)
    # the automatic disarm comes disarm_delay_s after landing
    assert all(due == (t >= landed_at + DEFAULTS.disarm_delay_s - 1e-9) for t, _, _, due in trace)


def test_thrust_cut_at_touchdown_lands_after_the_whole_trigger_time():
    trace = touch_down(LandDetector())
    total = DEFAULTS.ground_contact_s + DEFAULTS.maybe_landed_s + DEFAULTS.landed_s
    assert total == pytest.approx(1.0)  # PX4's LNDMC_TRIG_TIME
    assert first_time(trace, DetectorState.LANDED) == pytest.approx(0.1 + total)


def test_takeoff_leaves_landed_as_soon_as_the_thrust_rises():
    """Landed and armed; from t = 1 s the thrust ramps to 1.3 of hover in 0.5 s, then the vehicle climbs."""
    det = LandDetector()
    inputs = []
    for k in range(300):
        t = t_of(k)
        thrust = min(1.3, max(0.0, (t - 1.0) / 0.5 * 1.3))
        climbing = t > 1.4
        inputs.append(dict(GROUND, thrust_ratio=thrust, vz_up_m_s=1.0 if climbing else 0.0,
                           height_m=(t - 1.4) if climbing else 0.0))
    trace = run(det, inputs)
    assert all(s == DetectorState.LANDED for t, s, *_ in trace if t <= 1.0)
    for (t, s, r, _), kw in zip(trace, inputs, strict=True):
        if kw["thrust_ratio"] > DEFAULTS.contact_thrust_ratio:
            assert s == DetectorState.IN_AIR and r == LandedState.IN_AIR, t
        elif kw["thrust_ratio"] > DEFAULTS.min_thrust_ratio:
            assert s == DetectorState.GROUND_CONTACT and r == LandedState.TAKEOFF, t
    assert not det.disarm_due


def test_armed_on_the_ground_without_a_flight_does_not_ask_to_disarm():
    det = LandDetector()
    run(det, [GROUND] * 1000)
    assert det.state == DetectorState.LANDED and not det.disarm_due


@pytest.mark.parametrize("case", ["parametric", "pid_tumbling", "no_height"])
def test_free_fall_from_1000_m_is_in_the_air_all_through(case):
    """The paper's runs: held at 1000 m (disarmed), released at t = 0; no ground. The thrust is 12 % short
    (parametric), or anything at all while tumbling (PID), and the vertical speed starts at 0."""
    det = LandDetector()
    inputs = [dict(GROUND, armed=False, height_m=1000.0, free_fall=True)] * 100  # the hold
    for k in range(3000):
        t = k * DT
        a = 0.12 * G if case == "parametric" else G * (1.0 - 0.5 * (1 + math.sin(t)))
        thrust = 1.0 if case == "parametric" else (0.0 if k % 50 < 5 else 2.0 * abs(math.sin(3 * t)))
        rates = (0.0, 0.0, 0.0) if k % 50 < 5 else (5 * math.sin(t), 3 * math.cos(t), 0.0)
        inputs.append(dict(GROUND, vz_up_m_s=-a * t, height_m=None if case == "no_height" else 1000 - a * t * t / 2,
                           thrust_ratio=thrust, rates_rad_s=rates, free_fall=True))
    trace = run(det, inputs)
    assert all(s == DetectorState.IN_AIR and r == LandedState.IN_AIR for _, s, r, _ in trace)
    assert not det.disarm_due


@pytest.mark.parametrize("vz", [-5.0, -300.0, 3.0])
def test_moving_fast_vertically_is_in_the_air_with_ground_too(vz):
    det = LandDetector()
    for armed in (True, False):
        det.reset()
        trace = run(det, [dict(GROUND, armed=armed, vz_up_m_s=vz, height_m=None)] * 300)
        assert all(s == DetectorState.IN_AIR for _, s, *_ in trace)


@pytest.mark.parametrize("field, at_most", [("vz_up_m_s", DetectorState.IN_AIR), ("height_m", DetectorState.IN_AIR),
                                             ("thrust_ratio", DetectorState.IN_AIR),
                                             ("rates_rad_s", DetectorState.GROUND_CONTACT)])
def test_a_non_finite_input_fails_its_check(field, at_most):
    """NaN fails every comparison: a NaN speed, height or thrust is in the air; NaN rates are never landed."""
    det = LandDetector()
    bad = (math.nan, 0.0, 0.0) if field == "rates_rad_s" else math.nan
    trace = run(det, [dict(GROUND, **{field: bad})] * 200)
    assert all(s <= at_most for _, s, *_ in trace) and trace[-1][1] == at_most


@pytest.mark.parametrize("change", [dict(vz_max_m_s=-0.1), dict(landed_s=math.inf), dict(min_thrust_ratio=0.5),
                                    dict(widen_when_landed=0.5), dict(height_max_m=math.nan)])
def test_bad_settings_are_refused(change):
    with pytest.raises(ValueError, match="land detector"):
        LandDetector(DEFAULTS._replace(**change))


# --- each threshold's edge --------------------------------------------------------------------------

VZ_WIDE = DEFAULTS.vz_max_m_s * DEFAULTS.widen_when_landed
ROT_WIDE = DEFAULTS.rot_max_rad_s * DEFAULTS.widen_when_landed
# (name, on the ground with this once touched down: inside, outside, state reached inside, state outside)
EDGES = [
    ("vz down", dict(vz_up_m_s=-(DEFAULTS.vz_max_m_s - EPS)), dict(vz_up_m_s=-(DEFAULTS.vz_max_m_s + EPS)),
     DetectorState.LANDED, DetectorState.IN_AIR),
    ("vz up", dict(vz_up_m_s=DEFAULTS.vz_max_m_s - EPS), dict(vz_up_m_s=DEFAULTS.vz_max_m_s + EPS),
     DetectorState.LANDED, DetectorState.IN_AIR),
    ("rotation", dict(rates_rad_s=(0.6 * (DEFAULTS.rot_max_rad_s - EPS), 0.8 * (DEFAULTS.rot_max_rad_s - EPS), 9.0)),
     dict(rates_rad_s=(0.6 * (DEFAULTS.rot_max_rad_s + EPS), 0.8 * (DEFAULTS.rot_max_rad_s + EPS), 0.0)),
     DetectorState.LANDED, DetectorState.GROUND_CONTACT),
    ("contact thrust", dict(thrust_ratio=DEFAULTS.contact_thrust_ratio - EPS),
     dict(thrust_ratio=DEFAULTS.contact_thrust_ratio + EPS), DetectorState.GROUND_CONTACT, DetectorState.IN_AIR),
    ("minimum thrust", dict(thrust_ratio=DEFAULTS.min_thrust_ratio - EPS),
     dict(thrust_ratio=DEFAULTS.min_thrust_ratio + EPS), DetectorState.LANDED, DetectorState.GROUND_CONTACT),
    ("height", dict(height_m=DEFAULTS.height_max_m - EPS), dict(height_m=DEFAULTS.height_max_m + EPS),
     DetectorState.LANDED, DetectorState.IN_AIR),
]


@pytest.mark.parametrize("name, inside, outside, reached, not_reached", EDGES, ids=[e[0] for e in EDGES])
def test_threshold_edges_on_the_way_down(name, inside, outside, reached, not_reached):
    assert touch_down(LandDetector(), **inside)[-1][1] == reached
    assert touch_down(LandDetector(), **outside)[-1][1] == not_reached


# once landed the speed and rotation limits are widened (PX4's 2.5); leaving is at once
# (name, inside, outside, state after 1 s inside, state at once outside)
LANDED_EDGES = [
    ("vz widened", dict(vz_up_m_s=-(VZ_WIDE - EPS)), dict(vz_up_m_s=-(VZ_WIDE + EPS)),
     DetectorState.LANDED, DetectorState.IN_AIR),
    ("rotation widened", dict(rates_rad_s=(0.0, ROT_WIDE - EPS, 0.0)), dict(rates_rad_s=(0.0, ROT_WIDE + EPS, 0.0)),
     DetectorState.LANDED, DetectorState.GROUND_CONTACT),
    ("minimum thrust", dict(thrust_ratio=DEFAULTS.min_thrust_ratio - EPS),
     dict(thrust_ratio=DEFAULTS.min_thrust_ratio + EPS), DetectorState.LANDED, DetectorState.GROUND_CONTACT),
    ("contact thrust", dict(thrust_ratio=DEFAULTS.contact_thrust_ratio - EPS),
     dict(thrust_ratio=DEFAULTS.contact_thrust_ratio + EPS), DetectorState.GROUND_CONTACT, DetectorState.IN_AIR),
    ("height", dict(height_m=DEFAULTS.height_max_m - EPS), dict(height_m=DEFAULTS.height_max_m + EPS),
     DetectorState.LANDED, DetectorState.IN_AIR),
]
TO_REPORTED = {DetectorState.LANDED: LandedState.ON_GROUND, DetectorState.IN_AIR: LandedState.IN_AIR,
               DetectorState.GROUND_CONTACT: LandedState.TAKEOFF}


@pytest.mark.parametrize("name, inside, outside, stays, leaves_to", LANDED_EDGES, ids=[e[0] for e in LANDED_EDGES])
def test_threshold_edges_once_landed(name, inside, outside, stays, leaves_to):
    for change, expected, n in ((inside, stays, 100), (outside, leaves_to, 1)):
        det = LandDetector()
        run(det, [GROUND] * 10)
        assert det.state == DetectorState.LANDED
        trace = run(det, [dict(GROUND, **change)] * n, k0=10)
        assert trace[-1][1:3] == (expected, TO_REPORTED[expected])


TIMES = LandDetectorSettings(ground_contact_s=0.2, maybe_landed_s=0.5, landed_s=0.7, disarm_delay_s=1.1)


@pytest.mark.parametrize("stage, after_s", [
    (DetectorState.GROUND_CONTACT, TIMES.ground_contact_s),
    (DetectorState.MAYBE_LANDED, TIMES.ground_contact_s + TIMES.maybe_landed_s),
    (DetectorState.LANDED, TIMES.ground_contact_s + TIMES.maybe_landed_s + TIMES.landed_s),
], ids=lambda v: getattr(v, "name", v))
def test_each_hysteresis_time_edge(stage, after_s):
    trace = touch_down(LandDetector(TIMES))
    before = [s for t, s, *_ in trace if t < 0.1 + after_s - DT / 2]
    assert max(before) < stage  # just inside the time: not yet
    assert first_time(trace, stage) == pytest.approx(0.1 + after_s)  # at it: there


@pytest.mark.parametrize("delay_s", [TIMES.disarm_delay_s, 0.0])
def test_disarm_delay_edge(delay_s):
    trace = touch_down(LandDetector(TIMES._replace(disarm_delay_s=delay_s)))
    landed_at = first_time(trace, DetectorState.LANDED)
    if delay_s == 0.0:
        assert not any(due for *_, due in trace)
    else:
        assert any(due for *_, due in trace)
        assert all(due == (t >= landed_at + delay_s - 1e-9) for t, _, _, due in trace)


# --- property -------------------------------------------------------------------------------------

# weighted towards the thresholds (small values) but any finite value may come
finite = st.floats(allow_nan=False, allow_infinity=False)
small = st.floats(-1.0, 1.0)
rate = st.one_of(st.just(0.0), st.floats(-0.3, 0.3), small, finite)
step = st.fixed_dictionaries(dict(
    dt=st.floats(1e-4, 0.5), armed=st.booleans(), free_fall=st.booleans(),
    vz_up_m_s=st.one_of(st.floats(-0.7, 0.7), small, st.floats(-400.0, 400.0), finite),
    height_m=st.one_of(st.none(), st.floats(-5.0, 5.0), finite),
    thrust_ratio=st.one_of(st.floats(0.0, 0.15), st.floats(0.0, 0.4), st.floats(0.0, 3.0), finite),
    rates_rad_s=st.tuples(rate, rate, finite),
))


@settings(max_examples=int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 50)), deadline=None)
@given(segments=st.lists(st.tuples(step, st.integers(1, 40)), min_size=1, max_size=30),
       widen=st.sampled_from([1.0, 1.7, DEFAULTS.widen_when_landed]))
def test_random_inputs_keep_the_state_sound(segments, widen):
    """Each segment holds one input for some steps (so that the hysteresis times can pass)."""
    s = DEFAULTS._replace(widen_when_landed=widen)
    det, t, prev = LandDetector(s), 0.0, None
    for item, n in segments:
        kw = dict(item)
        dt = kw.pop("dt")
        for _ in range(n):
            t += dt
            reported = det.update(t, **kw)
            assert isinstance(reported, LandedState) and reported != LandedState.UNDEFINED
            assert isinstance(det.state, DetectorState) and reported == det.landed_state
            widened = prev is not None and prev >= DetectorState.MAYBE_LANDED
            fast = abs(kw["vz_up_m_s"]) > s.vz_max_m_s * (widen if widened else 1.0)
            high = kw["height_m"] is not None and kw["height_m"] > s.height_max_m
            if fast or high or kw["free_fall"] or (kw["armed"] and kw["thrust_ratio"] > s.contact_thrust_ratio):
                assert det.state == DetectorState.IN_AIR  # at once, not after a hysteresis
            if widen == 1.0 and abs(kw["vz_up_m_s"]) > s.vz_max_m_s:
                assert det.state != DetectorState.LANDED
            if det.disarm_due:
                assert kw["armed"] and det.state == DetectorState.LANDED
            prev = det.state


@settings(max_examples=int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 50)), deadline=None)
@given(segments=st.lists(st.tuples(step, st.integers(1, 40)), min_size=1, max_size=30),
       descending=st.booleans(), pressed=st.booleans())
def test_the_in_air_shortcut_decides_as_the_full_checks(segments, descending, pressed):
    """``update`` skips its checks in the air when the ground is out of reach (``out_of_reach``): a detector
    without the shortcut, fed the same steps, reports the same at every step and holds the same clocks."""
    from unittest import mock

    import autopilot.commander.land_detector as ld

    fast, full = LandDetector(), LandDetector()
    t = 0.0
    for item, n in segments:
        kw = dict(item, descending=descending, pressed=pressed)
        dt = kw.pop("dt")
        for _ in range(n):
            t += dt
            a = fast.update(t, **kw)
            with mock.patch.object(ld, "out_of_reach", lambda *args: False):
                b = full.update(t, **kw)
            assert (a, fast.state, fast.flown, fast.disarm_due) == (b, full.state, full.flown, full.disarm_due)
            assert vars_of(fast) == vars_of(full)


def vars_of(det: LandDetector) -> tuple:
    return (det._from, tuple(h.since for h in (det._contact, det._maybe, det._landed, det._disarm)))


def test_a_commanded_descent_that_stops_low_is_ground_contact_whatever_the_thrust():
    """Landing (descending=True): low and still at hover thrust is ground contact after its time, never
    maybe landed (the thrust is not minimal); without the descent the same inputs are in the air."""
    det = LandDetector()
    run(det, [HOVER] * 5)
    trace = run(det, [dict(GROUND, thrust_ratio=1.0, descending=True)] * 100, k0=5)
    t_contact = first_time(trace, DetectorState.GROUND_CONTACT)
    assert t_contact is not None and t_contact - t_of(5) == pytest.approx(DEFAULTS.ground_contact_s, abs=DT + EPS)
    assert det.state == DetectorState.GROUND_CONTACT and det.landed_state == LandedState.LANDING
    other = LandDetector()
    run(other, [HOVER] * 5)
    run(other, [dict(GROUND, thrust_ratio=1.0)] * 100, k0=5)
    assert other.state == DetectorState.IN_AIR
    # the edge of the height check: just above LND_HGT_MAX is never contact, at it is
    edge = DEFAULTS.height_max_m
    for h, want in ((edge + EPS, DetectorState.IN_AIR), (edge, DetectorState.GROUND_CONTACT)):
        d = LandDetector()
        run(d, [HOVER] * 5)
        run(d, [dict(GROUND, height_m=h, thrust_ratio=1.0, descending=True)] * 100, k0=5)
        assert d.state == want, h


def test_a_vehicle_pressed_into_the_ground_is_landed_whatever_the_thrust():
    """pressed (the height hold pushes down with half its authority or more): low and still at the thrust the push
    leaves (about 0.72 of hover) is ground contact, maybe landed and landed after the three hysteresis times; the
    same inputs without it stay in the air (a vehicle driven into the ground, armed and in_air for ever); pressed
    but moving, or high, is in the air."""
    det = LandDetector()
    run(det, [HOVER] * 5)
    trace = run(det, [dict(GROUND, thrust_ratio=0.72, pressed=True)] * 150, k0=5)
    s = DEFAULTS
    t_landed = first_time(trace, DetectorState.LANDED)
    assert t_landed is not None
    assert t_landed - t_of(5) == pytest.approx(s.ground_contact_s + s.maybe_landed_s + s.landed_s, abs=3 * DT)
    assert det.landed_state == LandedState.ON_GROUND
    for kw in (dict(thrust_ratio=0.72), dict(thrust_ratio=0.72, pressed=True, vz_up_m_s=-0.5),
               dict(thrust_ratio=0.72, pressed=True, height_m=s.height_max_m + 1.0)):
        other = LandDetector()
        run(other, [HOVER] * 5)
        trace = run(other, [dict(GROUND, **kw)] * 150, k0=5)
        assert {state for _, state, *_ in trace} == {DetectorState.IN_AIR}, kw


def test_new_thresholds_keep_the_stage_reached():
    det = LandDetector()
    run(det, [GROUND] * 200)
    assert det.state == DetectorState.LANDED
    det.set_settings(LandDetectorSettings(vz_max_m_s=0.5))
    assert det.state == DetectorState.LANDED and det.settings.vz_max_m_s == 0.5
    with pytest.raises(ValueError, match="min_thrust_ratio"):
        det.set_settings(LandDetectorSettings(min_thrust_ratio=0.5, contact_thrust_ratio=0.2))
