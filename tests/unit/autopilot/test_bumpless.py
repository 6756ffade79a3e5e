"""Unit tests of the bumpless switch between the attitude laws (``start_from``): SAC -> PID and PID -> SAC.

The old law runs on a synthetic trajectory (a decaying oscillation of the angle, with its exact rate); at the
switch the new law is built fresh and started from the old law's last output. Bounds used below:

- with the inputs of the step the new law runs first, its first output equals the old law's last one to
  ``START_REL_TOL`` (1e-9) relative to ``|v| + G (|KP e| + |KD edot|)`` (plus ``START_ABS_TOL``, 1e-300),
  ``G = K(0)`` for SAC and 1 for PID;
- with the old law's last inputs, the jump is exactly the new law's response to one step's change of the
  inputs, ``G |KP de + KD dedot|``;
- without ``start_from`` (a fresh law, as the core did), the jump on the same trajectory exceeds 1 rad/s^2.
"""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control import AttitudeController, PidAxis, SacAxis
from autopilot.control.sac import START_ABS_TOL, START_REL_TOL
from autopilot.params import ParamStore
from autopilot.params.binding import bind
from autopilot.params.table import BY_NAME

pytestmark = pytest.mark.unit

DT = 1e-3
K_MAX = 350.0  # about 0.7 f_s at 1 kHz, a realistic bound of K
FACTORIES = {"sac": lambda **g: SacAxis(k_max=K_MAX, **g), "pid": lambda **g: PidAxis(**g)}
SWITCHES = [("sac", "pid"), ("pid", "sac")]
RESET_JUMP_MIN = 1.0  # rad/s^2: what today's switch (fresh law, no start_from) jumps by at least, below


def trajectory(i: int, phase: float = 0.3) -> tuple[float, float]:
    """Sample ``i`` of a decaying oscillation: angle (rad) and its exact rate (rad/s)."""
    t = i * DT
    a, tau, w = 0.2, 0.5, 2.0 * math.pi * 1.5
    d = math.exp(-t / tau)
    angle = a * d * math.cos(w * t + phase)
    rate = a * d * (-math.cos(w * t + phase) / tau - w * math.sin(w * t + phase))
    return angle, rate


def run(axis, n: int) -> float:
    """Run ``axis`` on samples ``0 .. n-1`` of the trajectory; return its last output."""
    v = math.nan
    for i in range(n):
        v = axis.update(DT, *trajectory(i))
    return v


def loop_gain(axis) -> float:
    """``G``: how the law's output scales ``KP e + KI I + KD edot`` (``K`` for SAC, 1 for PID)."""
    return axis.k if isinstance(axis, SacAxis) else 1.0


def scale(axis, v_prev: float, e: float, edot: float) -> float:
    g = axis.gains()
    return abs(v_prev) + loop_gain(axis) * (abs(g["kp"] * e) + abs(g["kd"] * edot))


@pytest.mark.parametrize("n", [100, 700, 1500])
@pytest.mark.parametrize("old_kind, new_kind", SWITCHES)
def test_switch_with_the_next_inputs_is_bumpless(old_kind: str, new_kind: str, n: int) -> None:
    old = FACTORIES[old_kind]()
    v_last = run(old, n)
    angle, rate = trajectory(n)
    new = FACTORIES[new_kind]()
    assert new.start_from(v_last, angle, rate, dt=DT) is True
    bound = START_REL_TOL * scale(new, v_last, angle, rate) + START_ABS_TOL  # with K(0), before it adapts
    v_first = new.update(DT, angle, rate)
    assert abs(v_first - v_last) <= bound
    # the guard: today's switch (a fresh law) jumps on the same trajectory
    fresh = FACTORIES[new_kind]()
    assert abs(fresh.update(DT, angle, rate) - v_last) > RESET_JUMP_MIN
    # ... and the new law keeps running on its own afterwards
    for i in range(n + 1, n + 50):
        assert math.isfinite(new.update(DT, *trajectory(i)))


@pytest.mark.parametrize("n", [100, 700, 1500])
@pytest.mark.parametrize("old_kind, new_kind", SWITCHES)
def test_switch_with_the_last_inputs_jumps_by_one_step_of_the_inputs(old_kind: str, new_kind: str, n: int) -> None:
    old = FACTORIES[old_kind]()
    v_last = run(old, n)
    (a0, r0), (a1, r1) = trajectory(n - 1), trajectory(n)
    new = FACTORIES[new_kind]()
    assert new.start_from(v_last, a0, r0, dt=DT)
    g, k = new.gains(), loop_gain(new)  # the K of the first step (it adapts in that step)
    jump = abs(new.update(DT, a1, r1) - v_last)
    expected = k * abs(g["kp"] * (a1 - a0) + g["kd"] * (r1 - r0))
    assert jump == pytest.approx(expected, rel=1e-6, abs=1e-9)
    fresh = FACTORIES[new_kind]()
    assert jump < abs(fresh.update(DT, a1, r1) - v_last) / 5.0


@pytest.mark.parametrize("old_kind, new_kind", SWITCHES)
def test_controller_switch_both_axes(old_kind: str, new_kind: str) -> None:
    params = ParamStore().as_dict()
    old = bind(params, rate_hz=1000.0).make_controller(old_kind)
    n = 400
    v = (math.nan, math.nan)
    for i in range(n):
        (ar, rr), (ap, rp) = trajectory(i), trajectory(i, phase=1.0)
        v = old.update(DT, ar, ap, rr, rp, 0.01, -0.02)
    (ar, rr), (ap, rp) = trajectory(n), trajectory(n, phase=1.0)
    new = bind(params, rate_hz=1000.0).make_controller(new_kind)
    assert new.start_from(v[0], v[1], ar, ap, rr, rp, 0.01, -0.02, dt=DT) is True
    v_new = new.update(DT, ar, ap, rr, rp, 0.01, -0.02)
    assert v_new == pytest.approx(v, rel=1e-9, abs=1e-12)
    fresh = bind(params, rate_hz=1000.0).make_controller(new_kind).update(DT, ar, ap, rr, rp, 0.01, -0.02)
    assert max(abs(fresh[0] - v[0]), abs(fresh[1] - v[1])) > RESET_JUMP_MIN


def _assert_as_reset(axis, gains: dict[str, float], kind: str) -> None:
    fresh = PidAxis(**gains) if kind == "pid" else SacAxis(**gains)
    assert axis.status() == fresh.status()
    assert axis.update(DT, 0.1, -0.3) == fresh.update(DT, 0.1, -0.3)
    assert axis.status() == fresh.status()


@pytest.mark.parametrize(
    "kind, gains",
    [
        ("pid", dict(kp=5.0, ki=0.0, kd=0.5)),
        ("sac", dict(kp=5.0, ki=0.0, kd=0.5, k_max=K_MAX)),
        ("sac", dict(k0=0.0, k_max=K_MAX)),  # K = 0: the output is 0 whatever the state
    ],
)
def test_no_integral_action_is_not_bumpless_and_leaves_the_law_reset(kind: str, gains: dict[str, float]) -> None:
    axis = PidAxis(**gains) if kind == "pid" else SacAxis(**gains)
    run(axis, 300)  # not fresh: start_from must reset it
    assert axis.start_from(7.5, 0.1, -0.3, dt=DT) is False
    _assert_as_reset(axis, gains, kind)


@pytest.mark.parametrize("kind", ["pid", "sac"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e308])
def test_non_finite_or_absurd_previous_output_leaves_the_law_reset(kind: str, bad: float) -> None:
    gains = {"ki": 1e-12} if bad == 1e308 else {}  # 1e308 / 1e-12 overflows the integral
    if kind == "sac":
        gains["k_max"] = K_MAX
    axis = PidAxis(**gains) if kind == "pid" else SacAxis(**gains)
    run(axis, 100)
    assert axis.start_from(bad, 0.1, -0.3) is False
    _assert_as_reset(axis, gains, kind)


@pytest.mark.parametrize("kind", ["pid", "sac"])
def test_bad_dt_changes_nothing(kind: str) -> None:
    axis = FACTORIES[kind]()
    run(axis, 100)
    before = axis.status()
    with pytest.raises(ValueError, match="dt"):
        axis.start_from(1.0, 0.1, 0.0, dt=0.0)
    assert axis.status() == before


@pytest.mark.parametrize("kind", ["pid", "sac"])
def test_gain_change_right_after_start_from_keeps_the_output(kind: str) -> None:
    axis = FACTORIES[kind]()
    assert axis.start_from(3.0, 0.1, -0.3, dt=DT)
    assert axis.status()["v"] == pytest.approx(3.0, rel=1e-12)
    axis.set_gains(kp=9.0, ki=1.7, kd=0.1)
    assert axis.update(DT, 0.1, -0.3) == pytest.approx(3.0, rel=1e-9)


# --- property: finite or reset, and bumpless when it says so ---------------------------------------


def _range(name: str) -> st.SearchStrategy[float]:
    p = BY_NAME[name]
    return st.floats(min_value=float(p.min), max_value=float(p.max), allow_nan=False, allow_infinity=False)


SAC_GAINS = st.fixed_dictionaries(
    {
        "kp": _range("SAC_KP"),
        "ki": _range("SAC_KI"),
        "kd": _range("SAC_KD"),
        "gamma": _range("SAC_GAMMA"),
        "sigma": _range("SAC_SIGMA"),
        "k0": _range("SAC_K0"),
        "pfc_q": _range("SAC_PFC_Q"),
        "pfc_p": _range("SAC_PFC_P"),
        # SAC_K_MAX = 0 means "automatic" (a positive bound from the stability limit); inf is no bound
        "k_max": st.one_of(
            st.just(math.inf), st.floats(min_value=1e-3, max_value=float(BY_NAME["SAC_K_MAX"].max))
        ),
        "dead_zone": _range("SAC_DEADZONE"),
    }
)
PID_GAINS = st.fixed_dictionaries({"kp": _range("PID_KP"), "ki": _range("PID_KI"), "kd": _range("PID_KD")})
FINITE = dict(allow_nan=False, allow_infinity=False)
STATES = st.tuples(
    st.one_of(st.floats(min_value=-1e6, max_value=1e6), st.floats()),  # v_prev, sometimes nan, inf, huge
    st.floats(min_value=-10.0, max_value=10.0, **FINITE),  # angle (rad), unwrapped
    st.floats(min_value=-100.0, max_value=100.0, **FINITE),  # rate (rad/s)
    st.floats(min_value=-1.0, max_value=1.0, **FINITE),  # reference (rad)
    st.floats(min_value=-10.0, max_value=10.0, **FINITE),  # reference rate (rad/s)
    st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-5.0, 5.0)), max_size=5),  # steps run before
)


def _check_property(axis, make, state) -> None:
    v_prev, angle, rate, ref, ref_rate, history = state
    for a, r in history:
        try:
            axis.update(DT, a, r)
        except ValueError:  # diverged (K overflowed with huge gains): start_from must recover it too
            break
    ok = axis.start_from(v_prev, angle, rate, ref, ref_rate, dt=DT)
    fresh = make()
    g_start = loop_gain(fresh)  # K(0) clipped to k_max for SAC, before any step adapts it
    e, edot = angle - ref, rate - ref_rate
    if ok:
        assert math.isfinite(axis.status()["integral"])
        bound = START_REL_TOL * scale(axis, v_prev, e, edot) + START_ABS_TOL  # with K before the step
        v_first = axis.update(DT, angle, rate, ref, ref_rate)
        assert math.isfinite(v_first)
        assert abs(v_first - v_prev) <= bound
    else:
        assert axis.status() == fresh.status()
        assert axis.update(DT, angle, rate, ref, ref_rate) == fresh.update(DT, angle, rate, ref, ref_rate)
        # refused only for a reason: no integral action, K = 0, or a previous output out of all proportion
        assert axis.gains()["ki"] < 1e-6 or g_start < 1e-6 or not abs(v_prev) <= 1e6


@settings(max_examples=int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 50)), deadline=None)
@given(gains=SAC_GAINS, state=STATES)
def test_property_sac_start_is_finite_or_reset(gains: dict[str, float], state) -> None:
    _check_property(SacAxis(**gains), lambda: SacAxis(**gains), state)


@settings(max_examples=int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 50)), deadline=None)
@given(gains=PID_GAINS, state=STATES)
def test_property_pid_start_is_finite_or_reset(gains: dict[str, float], state) -> None:
    _check_property(PidAxis(**gains), lambda: PidAxis(**gains), state)


def test_attitude_controller_refuses_per_axis() -> None:
    ctl = AttitudeController("pid", (PidAxis(), PidAxis()))
    assert ctl.start_from(1.0, math.nan, 0.1, 0.1, 0.0, 0.0, dt=DT) is False
    assert ctl.roll.status()["integral"] != 0.0  # the roll axis did start bumplessly
    assert ctl.pitch.status() == PidAxis().status()
