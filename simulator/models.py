"""The simulated world's models as plain data: the vehicle's parameters (the paper's Table 1, with what the
scenario perturbs), the layout of the parameter vector the compiled kernels read (``vehicle.py``,
``integrate.py``, ``sensors.py``), and the sensors' characteristics.

Nothing here is compiled, so that reading a scenario (``config.py``: the runners, ``vtav sitl``, a sweep's
planner) imports no compiler; the kernels take these values as arrays and constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plumbing.run_settings import DEFAULT_HOME
from protocols.kinds import Kinematics

# params indices
P_MASS, P_IX, P_IY, P_IZ, P_A, P_B, P_L0 = 0, 1, 2, 3, 4, 5, 6
P_ALPHA = 7  # 7, 8, 9
P_OMEGA_MAX, P_JD, P_G, P_LAG, P_DRAG, P_KIN, P_CLIP = 10, 11, 12, 13, 14, 15, 16
P_TAU = 17  # 17, 18, 19: an external body torque (the torque_disturbance fault)
N_PARAMS = 20

KIN_QUATERNION = 0.0
KIN_PAPER = 1.0


@dataclass
class VehicleParams:
    """The plant's truth (Table 1 of the paper); perturbations change ``alpha``."""

    mass_kg: float = 4.5
    ixx: float = 1.0 / 25.0
    iyy: float = 1.0 / 25.0
    izz: float = 3.0 / 25.0
    arm_a_m: float = 0.2 / math.sqrt(3.0)
    arm_b_m: float = 0.2
    arm_l0_m: float = 2.0 * 0.2 / math.sqrt(3.0)
    alpha: tuple[float, float, float] = (0.5, 0.5, 0.5)
    omega_max_rad_s: float = 10.0
    rotor_inertia: float = 1e-5
    gravity_m_s2: float = 9.81
    lag_rad_s: float = 0.0  # 0: no lag; else the bandwidth lambda of lambda/(s + lambda)
    drag_kg_s: float = 0.0  # linear aerodynamic drag, 0 in the paper
    kinematics: Kinematics = Kinematics.QUATERNION  # or PAPER: Euler-angle rates taken as body rates
    clip_command: bool = False  # clip the command to [0, Omega] before the lag too
    extra: dict = field(default_factory=dict)

    def as_array(self) -> np.ndarray:
        p = np.zeros(N_PARAMS)
        p[P_MASS], p[P_IX], p[P_IY], p[P_IZ] = self.mass_kg, self.ixx, self.iyy, self.izz
        p[P_A], p[P_B], p[P_L0] = self.arm_a_m, self.arm_b_m, self.arm_l0_m
        p[P_ALPHA : P_ALPHA + 3] = self.alpha
        p[P_OMEGA_MAX], p[P_JD], p[P_G] = self.omega_max_rad_s, self.rotor_inertia, self.gravity_m_s2
        p[P_LAG], p[P_DRAG] = self.lag_rad_s, self.drag_kg_s
        p[P_KIN] = KIN_PAPER if self.kinematics == Kinematics.PAPER else KIN_QUATERNION
        p[P_CLIP] = 1.0 if self.clip_command else 0.0
        return p

    @property
    def trim_rad_s(self) -> float:
        """Hover speed of each fan if all alphas were equal to their mean."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / sum(self.alpha))


@dataclass
class SensorConfig:
    noise: bool = True
    gyro_noise_density: float = 3.3937e-4  # rad/s/sqrt(Hz)
    gyro_bias_rw: float = 3.8785e-5  # rad/s^2/sqrt(Hz)
    gyro_bias_tau_s: float = 1000.0
    gyro_turn_on_bias: float = 0.0087  # rad/s, 1-sigma per axis
    accel_noise_density: float = 4.0e-3  # m/s^2/sqrt(Hz)
    accel_bias_rw: float = 0.0  # m/s^3/sqrt(Hz)
    accel_bias_tau_s: float = 300.0
    accel_turn_on_bias: float = 0.0  # m/s^2
    mag_noise_density: float = 4.0e-4  # gauss/sqrt(Hz)
    mag_field_ned_gauss: tuple[float, float, float] = (0.21, 0.0, 0.42)
    baro_noise_m: float = 0.05
    gps_rate_hz: float = 10.0
    gps_pos_noise_m: float = 0.3
    gps_vel_noise_m_s: float = 0.05
    home_lat_deg: float = DEFAULT_HOME[0]
    home_lon_deg: float = DEFAULT_HOME[1]
    home_alt_amsl_m: float = DEFAULT_HOME[2]
