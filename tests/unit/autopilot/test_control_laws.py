"""Unit tests of the attitude laws: SAC and PID against the paper's linear theory, adaptation, contracts."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.linalg import expm

from autopilot.control import (
    PID_DEFAULTS,
    SAC_DEFAULTS,
    AttitudeController,
    Pfc,
    PidAxis,
    SacAxis,
    sac_gain_limit,
    sac_gain_range,
    sac_loop_matrices,
    spectral_radius,
)
from autopilot.params import ParamStore, binding
from autopilot.params.binding import bind

pytestmark = pytest.mark.unit

OMEGA_T = math.sqrt(4.5 * 9.81 / 1.5)  # loop gain of the printed D at the nominal trim, 5.4249
PAPER = dict(kp=5.0, ki=0.5, kd=0.5, pfc_q=0.1, pfc_p=10.0)

AXIS_FACTORIES = {
    "sac": lambda: SacAxis(),
    "pid": lambda: PidAxis(),
}
STATUS_KEYS = {
    "sac": {"e", "edot", "integral", "y_pfc", "y_a", "k", "v", "bound_active"},
    "pid": {"e", "edot", "integral", "v", "k"},
}


def _plant_step(y: float, ydot: float, v: float, dt: float, gain: float) -> tuple[float, float]:
    """One RK4 step of y'' = gain v with v held (exact for the double integrator)."""

    def f(s: tuple[float, float]) -> tuple[float, float]:
        return s[1], gain * v

    s = (y, ydot)
    k1 = f(s)
    k2 = f((s[0] + dt / 2 * k1[0], s[1] + dt / 2 * k1[1]))
    k3 = f((s[0] + dt / 2 * k2[0], s[1] + dt / 2 * k2[1]))
    k4 = f((s[0] + dt * k3[0], s[1] + dt * k3[1]))
    return (
        s[0] + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
        s[1] + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
    )


def _closed_loop(axis, rate_hz: float, duration_s: float, y0: float, ydot0: float = 0.0,
                 gain: float = OMEGA_T, delay_samples: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Run an axis on the double integrator; return the sample times and the angle at each sample."""
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    y, ydot = y0, ydot0
    pending = [0.0] * delay_samples
    ys = np.empty(n + 1)
    ys[0] = y
    for i in range(n):
        v = axis.update(dt, y, ydot)
        if delay_samples:
            pending.append(v)
            v = pending.pop(0)
        y, ydot = _plant_step(y, ydot, v, dt, gain)
        ys[i + 1] = y
    return np.arange(n + 1) * dt, ys


# --- PFC -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [1e-3, 2e-3, 1e-4])
def test_pfc_step_response_is_exact_zoh(dt: float) -> None:
    q, p = 0.1, 10.0
    pfc = Pfc(q, p)
    outputs = [pfc.update(dt, 1.0) for _ in range(500)] + [pfc.y]
    t = np.arange(501) * dt
    assert np.allclose(outputs, q / p * (1.0 - np.exp(-p * t)), rtol=0, atol=1e-14)


def test_pfc_without_pole_is_an_integrator() -> None:
    pfc = Pfc(0.3, 0.0)
    for _ in range(100):
        pfc.update(1e-3, 2.0)
    assert pfc.y == pytest.approx(0.3 * 2.0 * 0.1, rel=1e-12)


def test_sac_pfc_state_is_the_pfc_driven_by_v() -> None:
    axis = SacAxis(**PAPER, gamma=1000.0, sigma=1e-3, k0=50.0)
    pfc = Pfc(PAPER["pfc_q"], PAPER["pfc_p"])
    dt = 1e-3
    for i in range(300):
        angle = 0.2 * math.cos(3.0 * i * dt)
        rate = -0.6 * math.sin(3.0 * i * dt)
        expected_y_pfc = pfc.y
        v = axis.update(dt, angle, rate)
        assert axis.status()["y_pfc"] == pytest.approx(expected_y_pfc, abs=1e-15)
        pfc.update(dt, v)


# --- adaptation law --------------------------------------------------------------------------------


def test_adaptive_gain_follows_the_closed_form_for_constant_y_a() -> None:
    gamma, sigma, k0, y_a, dt = 10.0, 2.0, 1.0, 0.5, 1e-3
    # kp = 1 and no other term: y_a = e exactly, whatever the command does
    axis = SacAxis(kp=1.0, ki=0.0, kd=0.0, gamma=gamma, sigma=sigma, k0=k0, pfc_q=0.0, pfc_p=10.0)
    ks = [axis.k]
    for _ in range(3000):
        axis.update(dt, y_a, 0.0)
        assert axis.status()["y_a"] == y_a
        ks.append(axis.k)
    n = np.arange(len(ks))
    k_inf = gamma * y_a**2 / sigma
    discrete = k_inf + (k0 - k_inf) * (1.0 - sigma * dt) ** n  # explicit Euler, exactly
    continuous = k_inf + (k0 - k_inf) * np.exp(-sigma * n * dt)
    assert np.allclose(ks, discrete, rtol=1e-10)
    assert np.max(np.abs(np.array(ks) - continuous)) < 2e-3 * k_inf


def test_adaptive_gain_uses_the_gain_before_adaptation_for_v() -> None:
    axis = SacAxis(kp=1.0, ki=0.0, kd=0.0, gamma=100.0, sigma=0.0, k0=3.0, pfc_q=0.0)
    v = axis.update(1e-3, 0.2, 0.0)
    st = axis.status()
    assert v == pytest.approx(-3.0 * 0.2)
    assert st["k"] == 3.0 and st["v"] == v
    assert st["k_next"] == pytest.approx(3.0 + 1e-3 * 100.0 * 0.04)


def test_upper_bound_clips_k_and_reports_it() -> None:
    axis = SacAxis(kp=1.0, ki=0.0, kd=0.0, gamma=1000.0, sigma=0.0, k0=50.0, pfc_q=0.0, k_max=60.0)
    active = []
    for _ in range(200):
        axis.update(1e-3, 0.5, 0.0)  # dK = 1000 * 0.25 * 1e-3 = 0.25 per step
        active.append(axis.status()["bound_active"])
        assert axis.k <= 60.0
    assert axis.k == 60.0
    assert not active[0] and active[-1]
    assert active.index(True) == 40  # 50 + 0.25 n > 60 first at n = 41 steps
    for _ in range(5):  # y_a = 0 and sigma > 0 would let it leave the bound; here sigma = 0: stays, unclipped
        axis.update(1e-3, 0.0, 0.0)
    assert axis.k == 60.0 and not axis.status()["bound_active"]


def test_dead_zone_stops_growth_but_not_the_leakage() -> None:
    axis = SacAxis(kp=1.0, ki=0.0, kd=0.0, gamma=1000.0, sigma=0.5, k0=50.0, pfc_q=0.0, dead_zone=0.1)
    for _ in range(100):
        axis.update(1e-3, 0.09, 0.0)
    assert axis.k == pytest.approx(50.0 * (1.0 - 0.5e-3) ** 100, rel=1e-12)  # leakage only
    k_before = axis.k
    axis.update(1e-3, 0.2, 0.0)
    assert axis.k == pytest.approx(k_before + 1e-3 * (1000.0 * 0.2**2 - 0.5 * k_before), rel=1e-12)
    assert axis.k > k_before  # outside the dead zone the gamma term acts again


def test_lowering_k_max_below_k_clips_k() -> None:
    axis = SacAxis(k0=50.0)
    axis.update(1e-3, 0.1, 0.0)
    assert axis.k > 50.0
    axis.set_gains(k_max=20.0)
    assert axis.k == 20.0 and axis.bound_active
    assert axis.update(1e-3, 0.1, 0.0) == pytest.approx(-20.0 * axis.status()["y_a"])


def test_k0_above_k_max_starts_clipped() -> None:
    axis = SacAxis(k0=500.0, k_max=100.0)
    assert axis.k == 100.0 and axis.bound_active


# --- bumpless gain changes -------------------------------------------------------------------------


def _run_some(axis, n: int = 250) -> tuple[float, float]:
    dt = 1e-3
    angle = rate = 0.0
    for i in range(n):
        angle = 0.1 + 0.05 * math.sin(5.0 * i * dt)
        rate = 0.25 * math.cos(5.0 * i * dt)
        axis.update(dt, angle, rate)
    return angle, rate


@pytest.mark.parametrize(
    "kind, change",
    [
        ("sac", dict(kp=9.0, ki=1.7, kd=0.1)),
        ("sac", dict(kp=1.0)),
        ("sac", dict(ki=3.0, pfc_q=0.3, pfc_p=4.0, gamma=10.0)),
        ("pid", dict(kp=9.0, ki=1.7, kd=0.1)),
        ("pid", dict(kd=2.0)),
    ],
)
def test_gain_change_is_bumpless(kind: str, change: dict[str, float]) -> None:
    axis = AXIS_FACTORIES[kind]()
    angle, rate = _run_some(axis)
    same = copy.deepcopy(axis)
    changed = copy.deepcopy(axis)
    changed.set_gains(**change)
    assert changed.gains() != same.gains()
    # the output the next step would give from the last (e, edot) is continuous across the change
    v_same = same.update(1e-3, angle, rate)
    v_changed = changed.update(1e-3, angle, rate)
    key = "y_a" if kind == "sac" else "v"
    assert changed.status()[key] == pytest.approx(same.status()[key], rel=1e-12, abs=1e-12)
    assert v_changed == pytest.approx(v_same, rel=1e-12, abs=1e-12)
    # ... and the new gains do act afterwards
    v_same = same.update(1e-3, angle + 0.05, rate + 0.3)
    v_changed = changed.update(1e-3, angle + 0.05, rate + 0.3)
    assert abs(v_changed - v_same) > 1e-6


def test_gain_change_without_bumpless_rule_would_jump() -> None:
    """Guard for the test above: replacing the gains on a fresh state does jump."""
    axis = PidAxis()
    angle, rate = _run_some(axis)
    fresh = PidAxis(kp=9.0, ki=1.7, kd=0.1)
    assert abs(fresh.update(1e-3, angle, rate) - axis.update(1e-3, angle, rate)) > 0.1


# --- contract of both axis laws ---------------------------------------------------------------------


@pytest.mark.parametrize("kind", sorted(AXIS_FACTORIES))
def test_axis_contract_interface_and_status(kind: str) -> None:
    axis = AXIS_FACTORIES[kind]()
    assert axis.kind == kind
    for name in ("update", "reset", "status", "set_gains", "gains"):
        assert callable(getattr(axis, name))
    assert set(axis.status()) >= STATUS_KEYS[kind]
    v = axis.update(1e-3, 0.1, 0.2, ref_rad=0.05, ref_rate_rad_s=0.1)
    st = axis.status()
    assert set(st) >= STATUS_KEYS[kind]
    assert st["e"] == pytest.approx(0.05) and st["edot"] == pytest.approx(0.1)
    assert st["v"] == v and v < 0.0  # positive error, negative command
    if kind == "pid":
        assert st["k"] is None
    else:
        assert st["y_a"] == pytest.approx(5.0 * 0.05 + 0.5 * 0.1)
        assert v == pytest.approx(-st["k"] * st["y_a"])


@pytest.mark.parametrize("kind", sorted(AXIS_FACTORIES))
def test_axis_contract_reset_equals_fresh(kind: str) -> None:
    fresh = AXIS_FACTORIES[kind]()
    used = AXIS_FACTORIES[kind]()
    _run_some(used, 500)
    assert used.status() != fresh.status()
    used.reset()
    assert used.status() == fresh.status()
    _, a = _closed_loop(fresh, 1000.0, 0.3, 0.2)
    _, b = _closed_loop(used, 1000.0, 0.3, 0.2)
    assert np.array_equal(a, b)
    assert used.status() == fresh.status()


@pytest.mark.parametrize("kind", sorted(AXIS_FACTORIES))
@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf])
def test_axis_contract_refuses_bad_dt(kind: str, dt: float) -> None:
    axis = AXIS_FACTORIES[kind]()
    with pytest.raises(ValueError, match=r"dt: .* accepted: a finite time step > 0"):
        axis.update(dt, 0.1, 0.0)


@pytest.mark.parametrize("kind", sorted(AXIS_FACTORIES))
def test_axis_contract_non_finite_input_keeps_state(kind: str) -> None:
    axis = AXIS_FACTORIES[kind]()
    _run_some(axis, 20)
    before = axis.status()
    twin = copy.deepcopy(axis)
    with pytest.raises(ValueError, match="accepted: finite"):
        axis.update(1e-3, math.nan, 0.0)
    assert axis.status() == before
    assert axis.update(1e-3, 0.1, 0.0) == twin.update(1e-3, 0.1, 0.0)


@pytest.mark.parametrize("kind", sorted(AXIS_FACTORIES))
@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf, "5", True])
def test_axis_contract_validates_gains(kind: str, bad: object) -> None:
    cls = SacAxis if kind == "sac" else PidAxis
    with pytest.raises(ValueError, match=r"^kp: .*accepted: a finite number >= 0"):
        cls(kp=bad)  # type: ignore[arg-type]
    axis = cls()
    gains = axis.gains()
    with pytest.raises(ValueError, match=r"^ki: "):
        axis.set_gains(ki=bad)  # type: ignore[arg-type]
    assert axis.gains() == gains
    with pytest.raises(ValueError, match="unknown gain"):
        axis.set_gains(kq=1.0)


def test_sac_k_max_must_be_positive() -> None:
    message = r"^k_max: 0.0 is out of range; accepted: a finite number > 0 or inf"
    with pytest.raises(ValueError, match=message):
        SacAxis(k_max=0.0)
    assert SacAxis(k_max=math.inf).gains()["k_max"] == math.inf


def test_defaults_are_table_2_of_the_paper() -> None:
    assert SacAxis().gains() == {**SAC_DEFAULTS, "k_max": math.inf, "dead_zone": 0.0}
    table_2 = dict(kp=5.0, ki=0.5, kd=0.5, gamma=1000.0, sigma=1e-3, k0=50.0, pfc_q=0.1, pfc_p=10.0)
    assert SAC_DEFAULTS == table_2
    assert PidAxis().gains() == PID_DEFAULTS == dict(kp=5.0, ki=0.5, kd=0.5)


# --- the two-axis controller -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["sac", "pid"])
def test_attitude_controller_is_two_independent_axes(kind: str) -> None:
    cls = SacAxis if kind == "sac" else PidAxis
    ctl = AttitudeController(kind, (cls(), cls()))
    roll, pitch = cls(), cls()
    for i in range(100):
        args = (0.2 * math.cos(i * 1e-2), -0.1 + 1e-3 * i, 0.05, -0.02)
        v_roll, v_pitch = ctl.update(1e-3, *args, ref_roll_rad=0.01, ref_pitch_rad=-0.02)
        assert v_roll == roll.update(1e-3, args[0], args[2], 0.01)
        assert v_pitch == pitch.update(1e-3, args[1], args[3], -0.02)
    st = ctl.status()
    assert st["kind"] == kind and st["roll"] == roll.status() and st["pitch"] == pitch.status()
    ctl.set_gains(kp=7.0)
    assert ctl.roll.gains()["kp"] == ctl.pitch.gains()["kp"] == 7.0
    with pytest.raises(ValueError, match="^kd: "):
        ctl.set_gains(kp=8.0, kd=-1.0)
    assert ctl.roll.gains()["kp"] == ctl.pitch.gains()["kp"] == 7.0
    ctl.reset()
    assert ctl.status()["roll"] == cls().status()


def test_attitude_controller_refuses_mismatched_axes() -> None:
    with pytest.raises(ValueError, match="accepted for kind 'sac': SacAxis"):
        AttitudeController("sac", (SacAxis(), PidAxis()))
    with pytest.raises(ValueError, match="kind: 'lqr' is not accepted"):
        AttitudeController("lqr", (SacAxis(), SacAxis()))
    axis = PidAxis()
    with pytest.raises(ValueError, match="same object"):
        AttitudeController("pid", (axis, axis))


def test_controllers_are_made_from_the_binding_of_the_parameters() -> None:
    store = ParamStore()
    sac = bind(store.as_dict(), rate_hz=1000.0).make_controller("sac")
    assert sac.kind == "sac"
    loop_gain = binding.mixer(store.as_dict()).loop_gain()
    assert loop_gain == pytest.approx(5.4249, abs=1e-12)  # the printed D with the CTL_TRIM* defaults
    limit = sac_gain_limit(1000.0, 0, loop_gain, **PAPER)
    assert sac.roll.gains()["k_max"] == pytest.approx(0.7 * limit, rel=1e-9)
    assert sac.roll.gains()["k0"] == 50.0 and sac.pitch.gains()["gamma"] == 1000.0
    slow = bind(store.as_dict(), rate_hz=500.0, delay_samples=1).make_controller("sac")
    assert slow.roll.gains()["k_max"] == pytest.approx(0.7 * sac_gain_limit(500.0, 1, loop_gain, **PAPER))
    assert slow.roll.gains()["k_max"] < 0.3 * sac.roll.gains()["k_max"]
    store.set("SAC_K_MAX", 250.0)
    assert bind(store.as_dict(), rate_hz=1000.0).make_controller("sac").pitch.gains()["k_max"] == 250.0
    store.set("CTL_TYPE", 1)
    b = bind(store.as_dict(), rate_hz=1000.0)
    pid = b.make_controller(b.controller)
    assert pid.kind == "pid" and pid.roll.gains() == PID_DEFAULTS


# --- against the paper's continuous-time transfer functions -----------------------------------------


def test_pid_closed_loop_has_the_papers_poles_and_response() -> None:
    g, kp, ki, kd = OMEGA_T, 5.0, 0.5, 0.5
    # x = [y, ydot, I], v = -(kp y + ki I + kd ydot), y'' = g v
    a = np.array([[0.0, 1.0, 0.0], [-g * kp, -g * kd, -g * ki], [1.0, 0.0, 0.0]])
    poles = np.sort_complex(np.linalg.eigvals(a))
    paper = np.sort_complex(np.roots([1.0, g * kd, g * kp, g * ki]))  # s^3 + g (KD s^2 + KP s + KI)
    assert np.allclose(poles, paper, atol=1e-9)
    assert np.all(poles.real < 0)

    def error(rate_hz: float) -> float:
        t, y = _closed_loop(PidAxis(kp, ki, kd), rate_hz, 3.0, 0.2)
        y_ct = np.array([(expm(a * ti) @ [0.2, 0.0, 0.0])[0] for ti in t[::50]])
        return float(np.max(np.abs(y[::50] - y_ct)))

    fine, coarse = error(10_000.0), error(2_000.0)
    assert fine < 1e-3 * 0.2
    assert fine < coarse / 3  # first order in dt: the discrete law converges to the continuous one


def test_sac_frozen_gain_closed_loop_has_the_derived_poles_and_response() -> None:
    g, k = OMEGA_T, 50.0
    kp, ki, kd, q, p = PAPER["kp"], PAPER["ki"], PAPER["kd"], PAPER["pfc_q"], PAPER["pfc_p"]
    # y_a = F(s) y + q/(s+p) v, v = -K y_a, y = g v / s^2  =>
    # s^3 (s + p) + K [g (KD s^2 + KP s + KI)(s + p) + q s^3] = 0
    char = np.polyadd(np.polymul([1, 0, 0, 0], [1, p]),
                      k * np.polyadd(g * np.polymul([kd, kp, ki], [1, p]), [q, 0, 0, 0]))
    # x = [y, ydot, I, y_pfc]; y_a = kp y + kd ydot + ki I + y_pfc
    c = np.array([kp, kd, ki, 1.0])
    a = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, -p]], dtype=float)
    a -= k * np.outer([0.0, g, 0.0, q], c)
    poles = np.sort_complex(np.linalg.eigvals(a))
    assert np.allclose(poles, np.sort_complex(np.roots(char)), rtol=1e-8)
    assert np.all(poles.real < 0)
    # the high-gain limit is the paper's T_dy denominator (q + KD) s^3 + (KP + p KD) s^2 + ... at g = 1
    assert np.allclose(np.polyadd(np.polymul([kd, kp, ki], [1, p]), [q, 0, 0, 0]),
                       [q + kd, kp + p * kd, ki + p * kp, p * ki])

    def error(rate_hz: float) -> float:
        axis = SacAxis(**PAPER, gamma=0.0, sigma=0.0, k0=k)
        t, y = _closed_loop(axis, rate_hz, 0.5, 0.2)
        y_ct = np.array([(expm(a * ti) @ [0.2, 0.0, 0.0, 0.0])[0] for ti in t[::20]])
        return float(np.max(np.abs(y[::20] - y_ct)))

    fine, coarse = error(10_000.0), error(2_000.0)
    assert fine < 1e-3 * 0.2
    assert fine < coarse / 3


# --- discrete stability limit ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "rate_hz, expected",
    [(500.0, 350.0), (1000.0, 700.0)],
)
def test_stability_limit_printed_is_about_0_7_fs(rate_hz: float, expected: float) -> None:
    limit = sac_gain_limit(rate_hz, 0, OMEGA_T, **PAPER)
    assert limit == pytest.approx(expected, rel=0.05)
    delayed = sac_gain_limit(rate_hz, 1, OMEGA_T, **PAPER)
    assert 0.4 < delayed / limit < 0.6  # one sample of delay roughly halves it


def test_stability_limit_inverse_b_is_higher_and_range_has_a_lower_end() -> None:
    printed = sac_gain_limit(1000.0, 0, OMEGA_T, **PAPER)
    inverse_b = sac_gain_limit(1000.0, 0, 1.0, **PAPER)
    assert inverse_b > 3.0 * printed
    k_lo, k_hi = sac_gain_range(1000.0, 0, OMEGA_T, **PAPER)
    assert 0.0 < k_lo < 1.0 < 50.0 < k_hi == printed
    a0, a1 = sac_loop_matrices(1000.0, 0, OMEGA_T, **PAPER)
    assert spectral_radius(a0 + 0.5 * k_lo * a1) > 1.0  # small K is unstable (poles leave s = 0 to the RHP)
    assert spectral_radius(a0 + 2.0 * k_lo * a1) < 1.0


def test_stability_limit_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match="delay_samples"):
        sac_gain_limit(1000.0, -1, OMEGA_T, **PAPER)
    with pytest.raises(ValueError, match="rate_hz"):
        sac_gain_limit(0.0, 0, OMEGA_T, **PAPER)


@pytest.mark.parametrize("rate_hz, delay_samples", [(500.0, 0), (1000.0, 0), (1000.0, 1)])
def test_stability_limit_separates_stable_from_unstable_runs_of_sac_axis(
    rate_hz: float, delay_samples: int
) -> None:
    limit = sac_gain_limit(rate_hz, delay_samples, OMEGA_T, **PAPER)

    def peak(k: float) -> float:
        axis = SacAxis(**PAPER, gamma=0.0, sigma=0.0, k0=k)
        _, y = _closed_loop(axis, rate_hz, 0.6, 0.0, ydot0=0.01, delay_samples=delay_samples)
        return float(np.max(np.abs(y[-100:])))

    assert peak(0.95 * limit) < 1e-3
    assert peak(1.05 * limit) > 1e-1
