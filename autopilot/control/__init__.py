"""Pure attitude control laws: the paper's adaptive controller (SAC), the PID, decoupling, gain bounds."""

from autopilot.control.attitude import (
    KINDS,
    AttitudeController,
    AxisController,
)
from autopilot.control.decoupling import (
    READINGS,
    Mixer,
    VehicleModel,
    decoupling_matrix,
    input_matrix,
    m_matrix,
    reading_from_index,
)
from autopilot.control.pid import PID_DEFAULTS, PidAxis
from autopilot.control.sac import SAC_DEFAULTS, Pfc, SacAxis, pfc_coefficients
from autopilot.control.stability import sac_gain_limit, sac_gain_range, sac_loop_matrices, spectral_radius

__all__ = [
    "KINDS",
    "PID_DEFAULTS",
    "READINGS",
    "SAC_DEFAULTS",
    "AttitudeController",
    "AxisController",
    "Mixer",
    "Pfc",
    "PidAxis",
    "SacAxis",
    "VehicleModel",
    "decoupling_matrix",
    "input_matrix",
    "m_matrix",
    "pfc_coefficients",
    "reading_from_index",
    "sac_gain_limit",
    "sac_gain_range",
    "sac_loop_matrices",
    "spectral_radius",
]
