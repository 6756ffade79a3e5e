"""Truth and sensor generator for estimator tests: a thrust-only rigid body (no drag), vectorised with numpy.

The attitude is given as ZYX Euler angles sampled at the IMU rate (smooth functions of time); the rates come
from them: body rates ``W(e) de/dt`` for rigid kinematics, ``de/dt`` itself under the paper's simplification.
Thrust acts along body -z (FRD), so in flight the specific force is exactly ``(0, 0, -T/m)`` and the world
acceleration is ``R (0, 0, -T/m) + g``; while held the vehicle does not move and the accelerometer reads the
reaction to gravity, ``R^T (0, 0, -g)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G = 9.81  # m/s^2
MASS_KG = 4.5
MAG_REF_NED = np.array((0.21, 0.0, 0.42))  # gauss


@dataclass
class Flight:
    """Truth (arrays over samples) and the simulated sensors."""

    t_s: np.ndarray  # (N,)
    euler: np.ndarray  # (N, 3) roll, pitch, yaw (rad); unwrapped under the paper's kinematics
    dcm: np.ndarray  # (N, 3, 3) body FRD -> NED
    rates: np.ndarray  # (N, 3) true body rates (rad/s)
    vel: np.ndarray  # (N, 3) NED m/s
    pos: np.ndarray  # (N, 3) NED m
    held: np.ndarray  # (N,) bool
    gyro: np.ndarray  # (N, 3) rad/s
    accel: np.ndarray  # (N, 3) m/s^2
    specific_force: np.ndarray  # (N, 3) noiseless accelerometer, m/s^2
    mag: np.ndarray  # (N, 3) gauss
    baro: np.ndarray  # (N,) m
    gyro_bias: np.ndarray  # (N, 3) rad/s
    gps_idx: np.ndarray  # (M,) sample indices with a GPS fix
    gps_pos: np.ndarray  # (M, 3) m
    gps_vel: np.ndarray  # (M, 3) m/s


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 on [0, 1] with zero first and second derivatives at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def euler_dcm(e: np.ndarray) -> np.ndarray:
    """(N, 3) ZYX Euler angles -> (N, 3, 3) body->world matrices Rz Ry Rx."""
    cr, sr = np.cos(e[:, 0]), np.sin(e[:, 0])
    cp, sp = np.cos(e[:, 1]), np.sin(e[:, 1])
    cy, sy = np.cos(e[:, 2]), np.sin(e[:, 2])
    R = np.empty((e.shape[0], 3, 3))
    R[:, 0, 0] = cp * cy
    R[:, 0, 1] = sr * sp * cy - cr * sy
    R[:, 0, 2] = cr * sp * cy + sr * sy
    R[:, 1, 0] = cp * sy
    R[:, 1, 1] = sr * sp * sy + cr * cy
    R[:, 1, 2] = cr * sp * sy - sr * cy
    R[:, 2, 0] = -sp
    R[:, 2, 1] = sr * cp
    R[:, 2, 2] = cr * cp
    return R


def quat_dcm(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z) -> (N, 3, 3) rotation matrices."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotation_error(R_true: np.ndarray, R_est: np.ndarray) -> np.ndarray:
    """Angle (rad) of R_true^T R_est for stacks of matrices."""
    c = (np.einsum("nij,nij->n", R_true, R_est) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def tilt_error(R_true: np.ndarray, R_est: np.ndarray) -> np.ndarray:
    """Angle (rad) between the true and estimated world down axis seen in the body (the third rows)."""
    c = np.einsum("ni,ni->n", R_true[:, 2, :], R_est[:, 2, :])
    return np.arccos(np.clip(c, -1.0, 1.0))


def _cumtrapz(y: np.ndarray, dt: float) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * dt, axis=0)
    return out


def simulate(
    euler: np.ndarray,
    held: np.ndarray,
    rng: np.random.Generator,
    *,
    rate_hz: float = 1000.0,
    kinematics: str = "rigid",
    thrust_n: np.ndarray | None = None,
    turn_on_bias: tuple[float, float, float] = (0.005, -0.005, 0.005),
    gyro_noise: float = 3.4e-4,  # rad/s/sqrt(Hz)
    accel_noise: float = 4e-3,  # m/s^2/sqrt(Hz)
    gyro_bias_rw: float = 3.9e-5,  # rad/s^2/sqrt(Hz)
    mag_std: float = 0.005,  # gauss per sample
    baro_std: float = 0.3,  # m per sample
    gps_vel_std: float = 0.05,
    gps_pos_std: float = 0.3,
    gps_every: int = 100,
    baro_alt0_m: float = 100.0,
) -> Flight:
    """Truth and sensors for an attitude history ``euler`` (N, 3) sampled at ``rate_hz``."""
    n = euler.shape[0]
    dt = 1.0 / rate_hz
    t = np.arange(n) * dt
    e_dot = np.gradient(euler, dt, axis=0, edge_order=2)
    e_dot[held] = 0.0
    roll, pitch = euler[:, 0], euler[:, 1]
    if kinematics == "rigid":
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        rates = np.stack((
            e_dot[:, 0] - e_dot[:, 2] * sp,
            e_dot[:, 1] * cr + e_dot[:, 2] * cp * sr,
            -e_dot[:, 1] * sr + e_dot[:, 2] * cp * cr,
        ), axis=1)
    elif kinematics == "paper":
        rates = e_dot.copy()
    else:
        raise ValueError(kinematics)
    R = euler_dcm(euler)
    if thrust_n is None:
        tilt_cos = np.clip(np.cos(roll) * np.cos(pitch), 0.3, 1.0)
        thrust_n = MASS_KG * G / tilt_cos
    g_ned = np.array((0.0, 0.0, G))
    f = np.zeros((n, 3))
    f[:, 2] = -thrust_n / MASS_KG
    f_held = -np.einsum("nji,j->ni", R, g_ned)  # R^T (0, 0, -g)
    f[held] = f_held[held]
    acc = np.einsum("nij,nj->ni", R, f) + g_ned
    acc[held] = 0.0
    vel = _cumtrapz(acc, dt)
    pos = _cumtrapz(vel, dt)
    bias = np.asarray(turn_on_bias, dtype=float) + np.cumsum(
        rng.normal(0.0, gyro_bias_rw * np.sqrt(dt), (n, 3)), axis=0
    )
    gyro = rates + bias + rng.normal(0.0, gyro_noise * np.sqrt(rate_hz), (n, 3))
    accel = f + rng.normal(0.0, accel_noise * np.sqrt(rate_hz), (n, 3))
    mag = np.einsum("nji,j->ni", R, MAG_REF_NED) + rng.normal(0.0, mag_std, (n, 3))
    baro = baro_alt0_m - pos[:, 2] + rng.normal(0.0, baro_std, n)
    gps_idx = np.arange(0, n, gps_every)
    gps_pos = pos[gps_idx] + rng.normal(0.0, gps_pos_std, (gps_idx.size, 3))
    gps_vel = vel[gps_idx] + rng.normal(0.0, gps_vel_std, (gps_idx.size, 3))
    return Flight(t, euler, R, rates, vel, pos, held, gyro, accel, f, mag, baro, bias, gps_idx, gps_pos,
                  gps_vel)


@dataclass
class Run:
    """Estimator outputs recorded every ``every`` samples."""

    idx: np.ndarray  # sample indices
    euler: np.ndarray  # (K, 3)
    quat: np.ndarray  # (K, 4)
    gyro_bias: np.ndarray  # (K, 3)
    tilt_std: np.ndarray  # (K,)
    aligned: np.ndarray  # (K,) bool
    innovation: np.ndarray  # (K,)
    gps_ok: np.ndarray  # (K,) bool


def run_filter(ekf, flight: Flight, *, every: int = 10, gps_vel_offset=None, gps_lost=None) -> Run:
    """Feed the flight to the estimator; ``gps_vel_offset`` (M, 3) is added to the GPS velocities, and the
    fixes where ``gps_lost`` (M,) is true are not given."""
    gyro = flight.gyro.tolist()
    accel = flight.accel.tolist()
    mag = flight.mag.tolist()
    baro = flight.baro.tolist()
    t = flight.t_s.tolist()
    held = flight.held.tolist()
    gps_vel = flight.gps_vel if gps_vel_offset is None else flight.gps_vel + gps_vel_offset
    lost = np.zeros(flight.gps_idx.size, bool) if gps_lost is None else gps_lost
    gps = {int(i): (p, v) for i, p, v, gone in zip(flight.gps_idx, flight.gps_pos.tolist(), gps_vel.tolist(),
                                                  lost, strict=True) if not gone}
    rec = []
    last_held = None
    for k in range(len(t)):
        if held[k] != last_held:
            ekf.set_held(held[k])
            last_held = held[k]
        ekf.update_imu(t[k], gyro[k], accel[k], mag[k], baro[k])
        fix = gps.get(k)
        if fix is not None:
            ekf.update_gps(t[k], fix[0], fix[1])
        if k % every == 0:
            est = ekf.estimate()
            rec.append((k, est.roll, est.pitch, est.yaw, *est.quaternion, *est.gyro_bias, est.tilt_std,
                        est.aligned, ekf.innovation_check(), est.gps_ok))
    a = np.array(rec, dtype=float)
    return Run(a[:, 0].astype(int), a[:, 1:4], a[:, 4:8], a[:, 8:11], a[:, 11], a[:, 12] > 0.5, a[:, 13],
               a[:, 14] > 0.5)
