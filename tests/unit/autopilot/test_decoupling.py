"""Unit tests of the decoupling matrix and the mixer against the paper's torque rows and linearisation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control import Mixer, VehicleModel, decoupling_matrix, input_matrix, m_matrix
from autopilot.params import ParamStore, binding

pytestmark = pytest.mark.unit

NOMINAL = VehicleModel()
OMEGA_T = math.sqrt(4.5 * 9.81 / (3 * 0.5))
NOMINAL_TRIM = (OMEGA_T, OMEGA_T, OMEGA_T)
PERTURBED_TRIM = (6.4249, 4.4249, 5.4249)  # the controller's belief in the paper's perturbed cases


def _accelerations(model: VehicleModel, omega: np.ndarray) -> np.ndarray:
    """(phi'', theta'', z'' + g) from the paper's rows, f_i = alpha_i omega_i^2 (no saturation)."""
    f0, f1, f2 = (al * w * w for al, w in zip(model.alpha, omega, strict=True))
    a, b, l0 = model.arm_a_m, model.arm_b_m, model.arm_l0_m
    tau_x = -b * (f1 - f2)
    tau_y = -l0 * f0 + a * (f1 + f2)
    f_z = f0 + f1 + f2
    return np.array([tau_x / model.ixx_kg_m2, tau_y / model.iyy_kg_m2, f_z / model.mass_kg])


def test_nominal_trim_is_5_4249() -> None:
    assert NOMINAL.hover_trim_rad_s() == pytest.approx(NOMINAL_TRIM)
    assert round(OMEGA_T, 4) == 5.4249


def test_m_rows_are_r_cross_f_of_the_fan_positions() -> None:
    a, b, l0 = NOMINAL.arm_a_m, NOMINAL.arm_b_m, NOMINAL.arm_l0_m
    positions = [(l0, 0.0, 0.0), (-a, -b, 0.0), (-a, b, 0.0)]  # paper frame: x forward, y left, z up
    torque_per_newton = np.array([np.cross(r, (0.0, 0.0, 1.0)) for r in positions]).T  # columns: fans
    m = m_matrix(NOMINAL)
    assert np.allclose(m[0], torque_per_newton[0] / NOMINAL.ixx_kg_m2)
    assert np.allclose(m[1], torque_per_newton[1] / NOMINAL.iyy_kg_m2)
    assert np.allclose(m[2], np.full(3, 1.0 / NOMINAL.mass_kg))
    assert NOMINAL.arm_l0_m == pytest.approx(2 * NOMINAL.arm_a_m)


@pytest.mark.parametrize("trim", [NOMINAL_TRIM, PERTURBED_TRIM])
@pytest.mark.parametrize("model", [NOMINAL, VehicleModel(alpha=(0.6, 0.3, 0.5), mass_kg=5.0)])
def test_b_is_the_linearisation_of_the_force_and_torque_rows(model: VehicleModel, trim) -> None:
    omega = np.array(trim)
    h = 1e-6
    fd = np.empty((3, 3))
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        fd[:, i] = (_accelerations(model, omega + step) - _accelerations(model, omega - step)) / (2 * h)
    assert np.allclose(input_matrix(model, trim), fd, rtol=1e-7, atol=1e-7)


def test_printed_reading_gives_omega_t_identity() -> None:
    d = decoupling_matrix(NOMINAL, NOMINAL_TRIM, "printed")
    assert np.allclose(input_matrix(NOMINAL, NOMINAL_TRIM) @ d, OMEGA_T * np.eye(3), atol=1e-9)
    # the Appendix's inv(2 alpha M) with a scalar alpha
    assert np.allclose(d, np.linalg.inv(2 * 0.5 * m_matrix(NOMINAL)))
    # and it does not depend on the trim
    assert np.allclose(decoupling_matrix(NOMINAL, PERTURBED_TRIM, "printed"), d)


@pytest.mark.parametrize("trim", [NOMINAL_TRIM, PERTURBED_TRIM])
def test_inverse_b_reading_gives_identity(trim) -> None:
    d = decoupling_matrix(NOMINAL, trim, "inverse_b")
    assert np.allclose(input_matrix(NOMINAL, trim) @ d, np.eye(3), atol=1e-12)


def test_printed_reading_per_fan_alpha() -> None:
    model = VehicleModel(alpha=(0.6, 0.3, 0.5))
    d = decoupling_matrix(model, NOMINAL_TRIM, "printed")
    assert np.allclose(m_matrix(model) @ np.diag([1.2, 0.6, 1.0]) @ d, np.eye(3))


def test_unknown_reading_is_refused() -> None:
    accepted = r"reading: 'transposed' is not accepted; accepted: 'printed', 'inverse_b'"
    with pytest.raises(ValueError, match=accepted):
        decoupling_matrix(NOMINAL, NOMINAL_TRIM, "transposed")
    with pytest.raises(ValueError, match="trim_rad_s"):
        decoupling_matrix(NOMINAL, (1.0, 2.0), "printed")
    with pytest.raises(ValueError, match="alpha"):
        VehicleModel(alpha=(0.5, 0.0, 0.5))


@pytest.mark.parametrize("reading", ["printed", "inverse_b"])
def test_mixer_is_trim_plus_d_v(reading: str) -> None:
    mixer = Mixer.from_model(NOMINAL, PERTURBED_TRIM, reading)
    d = decoupling_matrix(NOMINAL, PERTURBED_TRIM, reading)
    rng = np.random.default_rng(1)
    for v in rng.normal(scale=3.0, size=(20, 3)):
        out = mixer.mix(float(v[0]), float(v[1]), float(v[2]))
        assert all(type(w) is float for w in out)
        assert np.allclose(out, np.array(PERTURBED_TRIM) + d @ v, rtol=1e-13, atol=1e-13)
    assert mixer.mix(0.0, 0.0) == pytest.approx(PERTURBED_TRIM)


def test_mixer_commands_reach_the_believed_accelerations() -> None:
    mixer = Mixer.from_model(NOMINAL, NOMINAL_TRIM, "inverse_b")
    v = np.array([0.01, -0.02, 0.005])
    omega = np.array(mixer.mix(*v))
    acc = _accelerations(NOMINAL, omega) - _accelerations(NOMINAL, np.array(NOMINAL_TRIM))
    assert np.allclose(acc, v, rtol=2e-2, atol=1e-6)  # to first order in delta_omega


def test_mixer_clamps_only_when_asked() -> None:
    big = (400.0, -300.0, 0.0)
    free = Mixer.from_model(NOMINAL, NOMINAL_TRIM, "printed").mix(*big)
    assert max(free) > 10.0 and min(free) < 0.0  # the paper's unmodeled case needs unclipped commands
    clamped = Mixer.from_model(NOMINAL, NOMINAL_TRIM, "printed", clamp=True).mix(*big)
    assert all(0.0 <= w <= 10.0 for w in clamped)
    assert clamped == tuple(min(max(w, 0.0), 10.0) for w in free)


def test_loop_gain_of_each_reading() -> None:
    assert Mixer.from_model(NOMINAL, NOMINAL_TRIM, "printed").loop_gain() == pytest.approx(OMEGA_T)
    assert Mixer.from_model(NOMINAL, PERTURBED_TRIM, "inverse_b").loop_gain() == pytest.approx(1.0)
    perturbed = Mixer.from_model(NOMINAL, PERTURBED_TRIM, "printed")
    bd = input_matrix(NOMINAL, PERTURBED_TRIM) @ decoupling_matrix(NOMINAL, PERTURBED_TRIM, "printed")
    assert perturbed.loop_gain() == pytest.approx(max(abs(bd[0, 0]), abs(bd[1, 1])))
    assert perturbed.loop_gain() != pytest.approx(OMEGA_T, rel=1e-3)
    with pytest.raises(ValueError, match="no b_matrix"):
        Mixer(np.eye(3), NOMINAL_TRIM).loop_gain()


def test_mixer_from_params_follows_ctl_decouple_and_belief() -> None:
    store = ParamStore()
    printed = binding.mixer(store.as_dict())
    assert np.allclose(printed.d_matrix, decoupling_matrix(NOMINAL, (5.4249,) * 3, "printed"))
    assert printed.trim_rad_s == (5.4249, 5.4249, 5.4249)
    store.set("CTL_DECOUPLE", 1)
    store.set("CTL_TRIM0", 6.4249)
    store.set("VEH_ALPHA1", 0.3)
    other = binding.mixer(store.as_dict())
    model = VehicleModel(alpha=(0.5, 0.3, 0.5))
    trim = (6.4249, 5.4249, 5.4249)
    assert np.allclose(other.d_matrix, decoupling_matrix(model, trim, "inverse_b"))
    assert other.loop_gain() == pytest.approx(1.0)
