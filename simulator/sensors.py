"""Sensor models (IMU, magnetometer, barometer, GPS) in body FRD / world NED, with seeded noise and bias walks.

Noise defaults follow PX4's Gazebo IMU plugin: gyro 3.39e-4 rad/s/sqrt(Hz) white, 3.88e-5 rad/s^2/sqrt(Hz)
bias random walk (correlation 1000 s), turn-on bias 0.0087 rad/s; accelerometer 4e-3 m/s^2/sqrt(Hz) white.
The accelerometer is taken as calibrated (no turn-on bias, no bias walk) unless configured otherwise:
with a single attitude in the hold phase its horizontal bias cannot be told apart from tilt.
"""

from __future__ import annotations

import math

import numpy as np

from protocols.frames import vec_ned_to_paper, vec_paper_to_ned
from protocols.geo import geodetic_from_ne
from simulator.jit import njit
from simulator.models import P_G, P_KIN, SensorConfig
from simulator.vehicle import EULER, RATES, VEL, rotation_columns, specific_force_body

# noise vector layout drawn per step: accel white (0:3), gyro white (3:6), gyro walk (6:9), accel walk
# (9:12), mag white (12:15), baro (15)
N_NOISE = 16


#: Off the ground: no force but the flight's. Not to be written; left writable so that numba compiles one
#: kernel for it and the world's contact array alike (a read-only array is a type of its own: a compile in
#: flight at the first touchdown).
NO_CONTACT = np.zeros(3)


@njit
def isa(h_m):
    """International standard atmosphere (troposphere law, valid kilometres below sea level too): Pa, K."""
    t = 288.15 - 0.0065 * h_m
    return 101325.0 * (t / 288.15) ** 5.255877, t


@njit
def imu_kernel(x, u, p, held, contact, mag_w, block, row, sig, bias, home_alt, out):
    """One sample of accel, gyro, mag (paper's body frame), pressure (hPa), pressure altitude (m), temperature.

    ``contact``: the ground's acceleration over the last step (paper's world frame), felt on top of the
    forces of flight (zero off the ground). The noise of the sample is ``block[row]`` (taken here: a row
    view made in Python costs as much as the sample's arithmetic).

    ``sig``: white sigmas (accel, gyro, mag, baro), walk sigmas (gyro, accel), decays (gyro, accel);
    ``bias``: gyro (0:3) and accel (3:6) biases, advanced in place.
    """
    noise = block[row]
    r = np.empty((3, 3))
    rotation_columns(x, p, r)
    f = np.empty(3)
    if held:
        # held still: the support force, R^T (0, 0, g) in the paper's body frame
        for i in range(3):
            f[i] = r[2, i] * p[P_G]
    else:
        specific_force_body(x, u, p, f)
        for i in range(3):  # R^T contact
            f[i] += r[0, i] * contact[0] + r[1, i] * contact[1] + r[2, i] * contact[2]
    for i in range(3):
        bias[i] = bias[i] * sig[6] + sig[4] * noise[6 + i]
        bias[3 + i] = bias[3 + i] * sig[7] + sig[5] * noise[9 + i]
    for i in range(3):
        out[i] = f[i] + bias[3 + i] + sig[0] * noise[i]
        rate = 0.0 if held else x[RATES + i]
        out[3 + i] = rate + bias[i] + sig[1] * noise[3 + i]
    # the Earth's field, given in the paper's world frame, seen in the body: R^T m
    for i in range(3):
        mb = r[0, i] * mag_w[0] + r[1, i] * mag_w[1] + r[2, i] * mag_w[2]
        out[6 + i] = mb + sig[2] * noise[12 + i]
    h = home_alt + x[2] + sig[3] * noise[15]
    pa, t = isa(h)
    out[9] = pa / 100.0
    out[10] = h
    out[11] = t - 273.15


class SensorSuite:
    """Seeded sensor noise and biases; ``imu(...)`` fills one HIL_SENSOR sample, ``gps(...)`` one HIL_GPS fix."""

    BLOCK = 1024

    def __init__(self, cfg: SensorConfig, sensor_rate_hz: float, seed: int) -> None:
        self.cfg = cfg
        self.dt = 1.0 / sensor_rate_hz
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.gps_rng = np.random.Generator(np.random.PCG64(seed + 7919))
        on = 1.0 if cfg.noise else 0.0
        rt = math.sqrt(sensor_rate_hz)
        sdt = math.sqrt(self.dt)
        self.sig = np.array([
            on * cfg.accel_noise_density * rt,
            on * cfg.gyro_noise_density * rt,
            on * cfg.mag_noise_density * rt,
            on * cfg.baro_noise_m,
            on * cfg.gyro_bias_rw * sdt,
            on * cfg.accel_bias_rw * sdt,
            math.exp(-self.dt / cfg.gyro_bias_tau_s) if cfg.gyro_bias_tau_s > 0 else 1.0,
            math.exp(-self.dt / cfg.accel_bias_tau_s) if cfg.accel_bias_tau_s > 0 else 1.0,
        ])
        self.bias = np.zeros(6)
        self.bias[0:3] = on * cfg.gyro_turn_on_bias * self.rng.standard_normal(3)
        self.bias[3:6] = on * cfg.accel_turn_on_bias * self.rng.standard_normal(3)
        self.mag_world = np.array(vec_ned_to_paper(*cfg.mag_field_ned_gauss), dtype=float)
        self.out = np.zeros(12)
        self._home_alt = float(cfg.home_alt_amsl_m)  # the kernel's, read once (a float, as the kernel was built for)
        self._block = self.rng.standard_normal((self.BLOCK, N_NOISE))
        self._i = 0

    def imu(self, x, u, p, held: bool, contact=NO_CONTACT) -> np.ndarray:
        """accel (m/s^2), gyro (rad/s), mag (gauss) in the paper's body frame; pressure hPa, altitude m, degC.
        ``held``: the support force alone; else the forces of flight and the ground's ``contact``
        acceleration (paper's world frame, m/s^2)."""
        if self._i == self.BLOCK:
            self._block = self.rng.standard_normal((self.BLOCK, N_NOISE))
            self._i = 0
        i = self._i
        self._i = i + 1
        imu_kernel(x, u, p, held, contact, self.mag_world, self._block, i, self.sig, self.bias, self._home_alt,
                   self.out)
        return self.out

    def geodetic(self, x) -> tuple[float, float, float]:
        """lat, lon (deg), altitude AMSL (m) of the paper-frame position (x north, y west, z up)."""
        c = self.cfg
        north, east, _ = vec_paper_to_ned(x[0], x[1], x[2])
        lat, lon = geodetic_from_ne(c.home_lat_deg, c.home_lon_deg, north, east)
        return lat, lon, c.home_alt_amsl_m + x[2]

    def gps(self, x) -> tuple[float, float, float, tuple[float, float, float]]:
        """One GPS fix: lat, lon, alt with position noise, NED velocity with velocity noise."""
        c = self.cfg
        on = 1.0 if c.noise else 0.0
        n = self.gps_rng.standard_normal(6) * on
        noisy = np.array(x[0:3], dtype=float)
        noisy[0] += c.gps_pos_noise_m * n[0]
        noisy[1] += c.gps_pos_noise_m * n[1]
        noisy[2] += 1.5 * c.gps_pos_noise_m * n[2]
        lat, lon, alt = self.geodetic(noisy)
        vn, ve, vd = vec_paper_to_ned(x[VEL], x[VEL + 1], x[VEL + 2])
        vel = (vn + c.gps_vel_noise_m_s * n[3], ve + c.gps_vel_noise_m_s * n[4], vd + c.gps_vel_noise_m_s * n[5])
        return lat, lon, alt, vel


def truth_euler_paper(x, p) -> tuple[float, float, float]:
    """Roll, pitch, yaw in the paper's frame: the unwrapped integrals under the paper's kinematics."""
    if p[P_KIN] > 0.5:
        return float(x[EULER]), float(x[EULER + 1]), float(x[EULER + 2])
    from protocols.frames import quat_to_euler

    return quat_to_euler(x[6], x[7], x[8], x[9])
