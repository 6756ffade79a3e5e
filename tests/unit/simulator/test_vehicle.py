"""The paper's vehicle model: equilibrium, torque rows, linearisation, kinematics, integrator order, actuators."""

import math
from pathlib import Path

import numpy as np
import pytest

from simulator.integrate import advance, rk4_step
from simulator.vehicle import (
    EULER,
    QUAT,
    RATES,
    ROTOR,
    VEL,
    VehicleParams,
    body_wrench,
    derivative,
    fan_positions_flu,
    initial_state,
)

pytestmark = pytest.mark.unit

TRIM = math.sqrt(4.5 * 9.81 / 1.5)


def u_of(w, tilt=(0.0, 0.0), dist=(0.0, 0.0, 0.0)):
    u = np.zeros(8)
    u[0:3] = w
    u[3:5] = tilt
    u[5:8] = dist
    return u


@pytest.mark.parametrize("kin", ["quaternion", "paper"])
def test_hover_equilibrium_at_trim(kin):
    vp = VehicleParams(kinematics=kin)
    x = initial_state(vp, 0.0, 0.0, 0.0)
    dx = derivative(0.0, x, u_of([TRIM] * 3), vp.as_array())
    assert TRIM == pytest.approx(5.4249, abs=1e-4)
    assert np.max(np.abs(dx)) < 1e-12


def test_r_cross_f_equals_printed_torque_rows():
    vp = VehicleParams()
    a, b, l0 = vp.arm_a_m, vp.arm_b_m, vp.arm_l0_m
    r = fan_positions_flu(vp)
    for w in ([5.0, 6.0, 7.0], [9.0, 2.0, 4.0], [1.0, 8.0, 3.0]):
        f = [0.5 * wi * wi for wi in w]
        rxf = sum(np.cross(r[i], [0.0, 0.0, f[i]]) for i in range(3))
        printed = np.array([-b * (f[1] - f[2]), -l0 * f[0] + a * (f[1] + f[2]), 0.0])
        out = np.empty(6)
        body_wrench(initial_state(vp, 0, 0, 0), u_of(w), vp.as_array(), out)
        np.testing.assert_allclose(rxf, printed, atol=1e-12)
        np.testing.assert_allclose(out[3:6], printed, atol=1e-12)
        assert out[2] == pytest.approx(sum(f))


def test_tilt_moves_thrust_forward_and_gives_yaw_torque():
    vp = VehicleParams()
    out = np.empty(6)
    body_wrench(initial_state(vp, 0, 0, 0), u_of([TRIM] * 3, tilt=(0.3, -0.3)), vp.as_array(), out)
    f = 0.5 * TRIM ** 2
    assert out[0] == pytest.approx(f * math.sin(0.3) - f * math.sin(0.3), abs=1e-12)  # opposite tilts: no net x
    assert out[5] == pytest.approx(vp.arm_b_m * 2 * f * math.sin(0.3))
    body_wrench(initial_state(vp, 0, 0, 0), u_of([TRIM] * 3, tilt=(0.3, 0.3)), vp.as_array(), out)
    assert out[0] == pytest.approx(2 * f * math.sin(0.3))
    assert out[5] == pytest.approx(0.0, abs=1e-12)


def test_linearisation_matches_paper_b_matrix():
    """d(phi'', theta'', z'')/d(omega) by finite differences equals the analytic B = M diag(2 alpha omega_t)."""
    vp = VehicleParams(kinematics="paper")
    p = vp.as_array()
    x = initial_state(vp, 0.0, 0.0, 0.0)
    a, b, l0 = vp.arm_a_m, vp.arm_b_m, vp.arm_l0_m
    m_mat = np.array([[0, -b / vp.ixx, b / vp.ixx], [-l0 / vp.iyy, a / vp.iyy, a / vp.iyy],
                      [1 / vp.mass_kg] * 3])
    b_analytic = m_mat @ np.diag([2 * 0.5 * TRIM] * 3)
    h = 1e-6
    b_fd = np.zeros((3, 3))
    for j in range(3):
        w_hi, w_lo = [TRIM] * 3, [TRIM] * 3
        w_hi[j] += h
        w_lo[j] -= h
        d_hi = derivative(0.0, x, u_of(w_hi), p)
        d_lo = derivative(0.0, x, u_of(w_lo), p)
        b_fd[:, j] = (np.array([d_hi[RATES], d_hi[RATES + 1], d_hi[VEL + 2]])
                      - np.array([d_lo[RATES], d_lo[RATES + 1], d_lo[VEL + 2]])) / (2 * h)
    np.testing.assert_allclose(b_fd, b_analytic, rtol=1e-6)


def test_torque_free_rotation_keeps_angular_momentum():
    vp = VehicleParams(ixx=0.04, iyy=0.07, izz=0.12, rotor_inertia=0.0, gravity_m_s2=0.0)
    p = vp.as_array()
    x = initial_state(vp, 0.1, 0.2, 0.3, rates_rad_s=(1.0, 2.0, 3.0))
    u = u_of([0.0, 0.0, 0.0])
    inertia = np.diag([vp.ixx, vp.iyy, vp.izz])

    def h_world(x):
        qw, qx, qy, qz = x[QUAT:QUAT + 4]
        r = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                      [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                      [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])
        return r @ inertia @ x[RATES:RATES + 3]

    h0 = h_world(x)
    e0 = 0.5 * x[RATES:RATES + 3] @ inertia @ x[RATES:RATES + 3]
    x = advance(0.0, x, u, p, 10.0, 10000)
    np.testing.assert_allclose(h_world(x), h0, atol=1e-9)
    assert 0.5 * x[RATES:RATES + 3] @ inertia @ x[RATES:RATES + 3] == pytest.approx(e0, rel=1e-9)
    assert np.linalg.norm(x[RATES:RATES + 3] - [1.0, 2.0, 3.0]) > 0.1  # it really tumbled (Iy between)


def test_rk4_converges_at_fourth_order():
    vp = VehicleParams(ixx=0.04, iyy=0.07, izz=0.12, lag_rad_s=2.0)
    p = vp.as_array()
    x0 = initial_state(vp, 0.2, -0.1, 0.0, rates_rad_s=(1.0, -0.5, 0.3), rotor_rad_s=(5.0, 6.0, 4.0))
    u = u_of([6.0, 5.0, 5.5])
    ref = advance(0.0, x0, u, p, 1.0, 4096)
    errs = [np.linalg.norm(advance(0.0, x0, u, p, 1.0, n) - ref) for n in (16, 32, 64)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.7 < o < 4.3 for o in orders), orders


def test_lag_starts_at_trim_and_passes_unclamped_commands():
    vp = VehicleParams(lag_rad_s=2.0, kinematics="paper")
    p = vp.as_array()
    x = initial_state(vp, 0.0, 0.0, 0.0, rotor_rad_s=(TRIM,) * 3)
    u = u_of([40.0, -30.0, TRIM])  # several times Omega, and negative: must reach the lag unclipped
    x1 = advance(0.0, x, u, p, 0.1, 100)
    expect0 = 40.0 + (TRIM - 40.0) * math.exp(-0.2)
    expect1 = -30.0 + (TRIM + 30.0) * math.exp(-0.2)
    assert x1[ROTOR] == pytest.approx(expect0, rel=1e-8)
    assert x1[ROTOR + 1] == pytest.approx(expect1, rel=1e-8)
    # with the command clipped before the lag, the state can only approach [0, Omega]
    vpc = VehicleParams(lag_rad_s=2.0, kinematics="paper", clip_command=True)
    x2 = advance(0.0, x, u, vpc.as_array(), 0.1, 100)
    assert x2[ROTOR] == pytest.approx(10.0 + (TRIM - 10.0) * math.exp(-0.2), rel=1e-8)
    assert x2[ROTOR + 1] == pytest.approx(TRIM * math.exp(-0.2), rel=1e-8)


def test_saturation_acts_on_the_physical_speed():
    vp = VehicleParams()
    out = np.empty(6)
    body_wrench(initial_state(vp, 0, 0, 0), u_of([25.0, -3.0, 4.0]), vp.as_array(), out)
    assert out[2] == pytest.approx(0.5 * 100.0 + 0.0 + 0.5 * 16.0)


def test_additive_input_disturbance():
    vp = VehicleParams()
    out = np.empty(6)
    body_wrench(initial_state(vp, 0, 0, 0), u_of([4.0, 4.0, 4.0], dist=(1.0, 0.0, -1.0)), vp.as_array(), out)
    assert out[2] == pytest.approx(0.5 * (25.0 + 16.0 + 9.0))


def test_quaternion_and_paper_kinematics_agree_for_small_angles():
    w = [TRIM + 0.01, TRIM - 0.005, TRIM + 0.004]
    res = {}
    for kin in ("quaternion", "paper"):
        vp = VehicleParams(kinematics=kin)
        x = initial_state(vp, 0.01, -0.005, 0.0)
        res[kin] = advance(0.0, x, u_of(w), vp.as_array(), 0.5, 500)
    q = res["quaternion"][QUAT:QUAT + 4]
    from protocols.frames import quat_to_euler

    eul_q, eul_p = np.array(quat_to_euler(*q)), res["paper"][EULER:EULER + 3]
    scale = np.max(np.abs(eul_p))
    assert scale > 0.03  # the run really moved
    # they differ only at second order in the angles
    assert np.max(np.abs(eul_q - eul_p)) < 0.05 * scale
    assert np.max(np.abs(eul_q[:2] - eul_p[:2])) < 0.002 * scale
    np.testing.assert_allclose(res["quaternion"][0:6], res["paper"][0:6], atol=1e-3)


def test_paper_kinematics_carries_angles_unwrapped():
    vp = VehicleParams(kinematics="paper", gravity_m_s2=0.0, rotor_inertia=0.0)
    x = initial_state(vp, 0.0, 0.0, 0.0, rates_rad_s=(2.0, 0.0, 0.0))
    x = advance(0.0, x, u_of([0, 0, 0]), vp.as_array(), 5.0, 500)
    assert x[EULER] == pytest.approx(10.0)  # several radians, not wrapped to (-pi, pi]


def test_rk4_step_matches_advance_with_one_substep():
    vp = VehicleParams()
    x = initial_state(vp, 0.1, 0.0, 0.0)
    u = u_of([5.0, 6.0, 5.5])
    p = vp.as_array()
    np.testing.assert_array_equal(rk4_step(0.0, x, u, p, 0.001), advance(0.0, x, u, p, 0.001, 1))


def test_the_kernel_cache_is_named_by_every_kernel_source(tmp_path, monkeypatch):
    """An edit of any kernel file compiles afresh (numba alone checks only the file a kernel is in)."""
    import shutil

    from simulator import jit

    monkeypatch.delenv("VTAV_NUMBA_BASE", raising=False)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    src = Path(jit.__file__).parent
    for name in jit.KERNEL_FILES:
        shutil.copy(src / name, tmp_path / name)
    first = jit.cache_dir("0.60", tmp_path)
    assert first == jit.cache_dir("0.60", tmp_path) and first.parent == tmp_path / "cache"
    assert jit.cache_dir("0.61", tmp_path) != first
    (tmp_path / "vehicle.py").write_text((tmp_path / "vehicle.py").read_text() + "\n# an edit\n")
    assert jit.cache_dir("0.60", tmp_path) != first
