"""Loosely coupled INS/GPS error-state EKF for attitude and body rates (body FRD, world NED).

Design, equations and tuning: docs/estimator.md.

The nominal state (attitude, NED velocity and position, gyro bias, optional accelerometer bias) is propagated
at the sensor rate with plain floats; the error-state covariance is propagated every ``cov_decimation``
samples from accumulated delta-angle / delta-velocity; measurement updates (GPS velocity and position at
10 Hz, magnetometer heading, baro height, and while held: gravity, zero velocity and zero rate) use numpy.

Attitude error state: under ``kinematics='quaternion'`` (rigid-body kinematics, the simulator's name; the
earlier ``'rigid'`` is accepted for it) a rotation vector in the world frame,
``R_true = exp([dtheta]x) R`` (x, y are tilt, z is heading); under ``kinematics='paper'`` additive errors of
the unwrapped ZYX Euler angles, whose rates are the bias-corrected gyro (the paper's simplification).
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from protocols.frames import euler_to_quat, quat_to_euler  # noqa: F401  (re-exported)
from protocols.kinds import KINEMATICS, Kinematics

G_MPS2 = 9.81  # gravity, m/s^2, along +z of NED
_KINEMATICS_ALIASES = {"rigid": Kinematics.QUATERNION}  # the estimator's earlier name of the rigid body
MAX_DT_S = 0.05  # a longer gap between IMU samples is propagated as this much
_HIST_LEN = 64  # covariance steps of (t, v, p) kept to fuse GPS samples stamped in the past


class Estimate(NamedTuple):
    """One attitude / rate estimate; angles in rad (ZYX, NED / FRD), rates in rad/s (body FRD). Made at every
    step: a named tuple (a frozen dataclass costs several times as much to make)."""

    roll: float
    pitch: float
    yaw: float
    quaternion: tuple[float, float, float, float]  # body FRD -> world NED, (w, x, y, z)
    p: float
    q: float
    r: float
    vel_ned: tuple[float, float, float]  # m/s
    gyro_bias: tuple[float, float, float]  # rad/s, body FRD
    tilt_std: float  # rad, 1-sigma of the tilt (roll/pitch) error
    aligned: bool
    yaw_std: float = 0.0  # rad, 1-sigma
    pos_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, relative to the first GPS fix
    t_s: float = 0.0
    gps_ok: bool = True  # horizontal velocity and position are aided (a fix within gps_timeout_s)


def quat_to_dcm(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Body->world rotation matrix of a unit quaternion."""
    return np.array((
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    ))


def _dcm_quat(w: float, x: float, y: float, z: float) -> tuple:
    """The elements of :func:`quat_to_dcm`, row by row, as floats."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def euler_to_dcm(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body->world rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array((
        (cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy),
        (cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy),
        (-sp, sr * cp, cr * cp),
    ))


def _skew(x: float, y: float, z: float) -> np.ndarray:
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """Roll and pitch (rad) of a vehicle at rest from the specific force (reads (0, 0, -g) level)."""
    return math.atan2(-ay, -az), math.atan2(ax, math.hypot(ay, az))


def _level_heading(roll: float, pitch: float, mx: float, my: float, mz: float) -> float:
    """Heading (rad) of the body field de-rotated by roll and pitch: atan2 of (Ry(pitch) Rx(roll) m)_y, _x."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    y1 = cr * my - sr * mz
    z1 = sr * my + cr * mz
    return math.atan2(y1, cp * mx + sp * z1)


class AttitudeEkf:
    """INS/GPS error-state EKF; call :meth:`update_imu` per HIL_SENSOR and :meth:`update_gps` per HIL_GPS.

    Parameters
    ----------
    kinematics : {'quaternion', 'paper'}
        Quaternion (rigid-body) kinematics, or the paper's Euler angles integrated from the rates (carried
        unwrapped); :class:`protocols.kinds.Kinematics`, as the simulator's. ``'rigid'`` is taken as
        ``'quaternion'``.
    gyro_noise : float
        Gyro white noise density, rad/s/sqrt(Hz) (per-sample std = density * sqrt(rate)).
    accel_noise : float
        Accelerometer white noise density, m/s^2/sqrt(Hz).
    gyro_bias_rw : float
        Gyro bias random walk, rad/s^2/sqrt(Hz).
    gps_vel_std, gps_pos_std : float
        GPS velocity (m/s) and position (m) 1-sigma, per axis.
    mag_std : float
        Magnetometer per-sample 1-sigma, gauss, per axis (heading noise = mag_std / horizontal field).
    mag_ref_ned : tuple of 3 floats or None
        Earth field in NED, gauss; only its horizontal direction (the declination) is used. None: the
        declination is ``mag_declination_rad`` (0: magnetic north is true north).
    cov_decimation : int
        IMU samples per covariance propagation step (and per held / magnetometer / baro update).
    accel_bias : bool
        Estimate an accelerometer bias (3 more states); off by default (see docs/estimator.md). Its
        initial 1-sigma is ``accel_bias_std`` (m/s^2) and its random walk ``accel_bias_rw`` (m/s^3/sqrt(Hz));
        a horizontal bias is not separable from tilt while the attitude is constant, so the tilt std
        cannot fall below about accel_bias_std / g during a hold: raise ``align_tilt_std`` to match.
    mag_declination_rad : float
        Heading of the horizontal field when ``mag_ref_ned`` is None, rad.
    baro_std : float
        Baro altitude 1-sigma, m (fused at a tenth of the covariance rate; its offset is the first mean
        after the position was last set from a GPS fix, so that the barometer and the GPS agree on the
        height they start from).
    innovation_gate : float
        A GPS velocity / position, magnetometer or baro update whose largest normalised innovation exceeds
        this (sigmas) is rejected.
    gps_reset_s, mag_reset_s : float
        After this long with every GPS (or baro) / magnetometer update rejected, velocity and position are
        reset to the GPS fix (the baro offset is taken again) / the heading is reset from the field.
    gps_vel_limit_m_s : float
        A GPS velocity with a component at or beyond this (m/s) is taken as clamped (HIL_GPS carries int16
        cm/s, 327.67 m/s at most) and only the position of that fix is used.
    gps_timeout_s : float
        With no fix for this long (IMU clock) the estimate's ``gps_ok`` is False: velocity and position are
        dead reckoning. The next fix resets them (counted in ``gps_regained``) rather than being compared.
    align_min_s, align_tilt_std, align_yaw_std, align_bias_std : float
        :attr:`aligned` needs this much data (s) and 1-sigma tilt (rad), heading (rad) and largest gyro
        bias (rad/s) at or below these.
    """

    def __init__(
        self,
        kinematics: Kinematics | str = Kinematics.QUATERNION,
        gyro_noise: float = 3.4e-4,
        accel_noise: float = 4e-3,
        gyro_bias_rw: float = 3.9e-5,
        gps_vel_std: float = 0.05,
        gps_pos_std: float = 0.3,
        mag_std: float = 0.005,
        mag_ref_ned: tuple[float, float, float] | None = None,
        cov_decimation: int = 10,
        *,
        mag_declination_rad: float = 0.0,
        baro_std: float = 0.5,
        accel_bias: bool = False,
        accel_bias_rw: float = 6e-3,
        accel_bias_std: float = 0.1,
        innovation_gate: float = 5.0,
        gps_reset_s: float = 2.0,
        mag_reset_s: float = 5.0,
        gps_vel_limit_m_s: float = 327.0,
        gps_timeout_s: float = 1.0,
        align_min_s: float = 1.0,
        align_tilt_std: float = 0.005,
        align_yaw_std: float = 0.05,
        align_bias_std: float = 1e-3,
    ) -> None:
        kin = _KINEMATICS_ALIASES.get(kinematics, kinematics) if isinstance(kinematics, str) else kinematics
        if kin not in KINEMATICS:
            raise ValueError(f"kinematics {kinematics!r}: accepted {', '.join(KINEMATICS)}")
        if int(cov_decimation) != cov_decimation or cov_decimation < 1:
            raise ValueError(f"cov_decimation {cov_decimation!r}: must be an integer >= 1")
        for name, val in (("gyro_noise", gyro_noise), ("accel_noise", accel_noise),
                          ("gps_vel_std", gps_vel_std), ("gps_pos_std", gps_pos_std), ("mag_std", mag_std),
                          ("baro_std", baro_std), ("innovation_gate", innovation_gate)):
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} {val!r}: must be finite and > 0")
        self.kinematics = Kinematics(kin)
        self._rigid = self.kinematics is Kinematics.QUATERNION
        self._gyro_noise = float(gyro_noise)
        self._accel_noise = float(accel_noise)
        self._gps_vel_var = float(gps_vel_std) ** 2
        self._gps_pos_var = float(gps_pos_std) ** 2
        self._mag_std = float(mag_std)
        self._baro_var = float(baro_std) ** 2
        self._gate = float(innovation_gate)
        self._gps_reset_s = float(gps_reset_s)
        self._mag_reset_s = float(mag_reset_s)
        self._gps_vel_limit = float(gps_vel_limit_m_s)
        self._gps_timeout_s = float(gps_timeout_s)
        self.gps_regained = 0  # fixes that came back after gps_timeout_s without one (each a reset)
        if mag_ref_ned is not None:
            self._mag_heading_ref = math.atan2(float(mag_ref_ned[1]), float(mag_ref_ned[0]))
        else:
            self._mag_heading_ref = float(mag_declination_rad)
        self._ndec = int(cov_decimation)
        self.defer_covariance = False
        self._cov_due = False
        self._accel_bias = bool(accel_bias)
        self._accel_bias_var = float(accel_bias_std) ** 2
        self._n = 15 if accel_bias else 12
        n = self._n
        # continuous process noise densities on the diagonal (per second)
        qd = np.zeros(n)
        qd[0:3] = gyro_noise**2
        qd[3:6] = accel_noise**2
        qd[9:12] = gyro_bias_rw**2
        if accel_bias:
            qd[12:15] = accel_bias_rw**2
        self._qd = qd
        self._eye = np.eye(n)
        # the covariance step's arrays, made once and filled in place (the per-step path allocates none):
        # the transition matrix (its identity part never changes, the blocks it sets are all rewritten each
        # step), the product Phi P, and the process noise of the interval
        self._Phi = np.eye(n)
        self._PhiP = np.empty((n, n))
        self._qdT = np.empty(n)
        self._h_mag = np.zeros(n)  # the magnetometer's row of H
        self._outer = np.empty((n, n))  # K h^T P of a scalar update
        self._align_min_s = float(align_min_s)
        self._align_tilt_std = float(align_tilt_std)
        self._align_yaw_std = float(align_yaw_std)
        self._align_bias_std = float(align_bias_std)
        self._held = False
        self.reset()

    # ------------------------------------------------------------------ public

    def reset(self) -> None:
        """Forget everything: the next IMU sample initialises the filter again."""
        self._init = False
        self._t = 0.0
        self._t0 = 0.0
        # nominal state: attitude (q w x y z, or roll pitch yaw + unused), v NED, p NED, gyro bias, accel bias
        self._s = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self._e = [0.0, 0.0, 0.0]  # paper kinematics: unwrapped roll, pitch, yaw (rad)
        # previous sample: raw gyro (rad/s) and world specific force (m/s^2), for the trapezoidal rule
        self._prev = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        # accumulators over a covariance step: dt, world dv (3), body dv (3), raw gyro dtheta (3), samples
        self._acc = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0]
        self._mag_acc = [0.0, 0.0, 0.0, 0]
        self._baro_acc = [0.0, 0]
        self._rates = (0.0, 0.0, 0.0)
        self._P = np.zeros((self._n, self._n))
        self._hist: deque[tuple[float, ...]] = deque(maxlen=_HIST_LEN)
        self._yaw_init = False
        self._baro_offset: float | None = None
        self._gps_init = False
        self._gps_t = 0.0  # IMU clock of the last fix
        self._gps_vel_ok_t = 0.0
        self._gps_pos_ok_t = 0.0
        self._mag_ok_t = 0.0
        self._baro_ok_t = 0.0
        self._ratios = {"gps_vel": 0.0, "gps_pos": 0.0, "mag": 0.0, "baro": 0.0}
        self._aligned = False
        self._tilt_std = math.inf
        self._yaw_std = math.inf
        self._bias_std = math.inf
        self._mag_seen = False
        self._steps = 0

    def set_held(self, held: bool) -> None:
        """Tell the filter the vehicle is held still (gravity, zero-velocity and zero-rate updates) or not."""
        self._held = bool(held)

    @property
    def held(self) -> bool:
        return self._held

    @property
    def aligned(self) -> bool:
        """True once tilt, heading and gyro bias have converged (latched until :meth:`reset`)."""
        return self._aligned

    def alignment_report(self) -> str:
        """What has not converged yet, for the pre-arm message; the empty string once aligned."""
        if self._aligned:
            return ""
        if not self._init:
            return "estimator: no IMU data"
        why = []
        age = self._t - self._t0
        if age < self._align_min_s:
            why.append(f"data {age:.1f}/{self._align_min_s:.1f} s")
        if not self._tilt_std <= self._align_tilt_std:
            why.append(f"tilt std {self._tilt_std:.4f} > {self._align_tilt_std:.4f} rad")
        if not self._mag_seen:
            why.append("heading: no magnetometer data")
        elif not self._yaw_std <= self._align_yaw_std:
            why.append(f"yaw std {self._yaw_std:.3f} > {self._align_yaw_std:.3f} rad")
        if not self._bias_std <= self._align_bias_std:
            why.append(f"gyro bias std {self._bias_std:.5f} > {self._align_bias_std:.5f} rad/s")
        return "; ".join(why) if why else "converging"

    def innovation_check(self) -> float:
        """Largest normalised innovation |nu_i| / sqrt(S_ii) of the latest GPS, mag and baro updates (sigmas).

        Values above ``innovation_gate`` (default 5) mean the measurement was rejected.
        """
        return max(self._ratios.values())

    def innovation_ratios(self) -> dict[str, float]:
        """The normalised innovations of the latest update of each kind (sigmas), for telemetry."""
        return dict(self._ratios)

    def estimate(self) -> Estimate:
        """The current estimate (unwrapped Euler angles under the paper's kinematics)."""
        s = self._s
        if self._rigid:
            quat = (s[0], s[1], s[2], s[3])
            roll, pitch, yaw = quat_to_euler(*quat)
        else:
            roll, pitch, yaw = self._e
            quat = euler_to_quat(roll, pitch, yaw)
        p, q, r = self._rates
        return Estimate(
            roll, pitch, yaw, quat, p, q, r, (s[4], s[5], s[6]), (s[10], s[11], s[12]),
            self._tilt_std, self._aligned, self._yaw_std, (s[7], s[8], s[9]), self._t,
            self._gps_init and self._t - self._gps_t <= self._gps_timeout_s,
        )

    def covariance(self) -> np.ndarray:
        """A copy of the error-state covariance (order: attitude 3, v 3, p 3, gyro bias 3, accel bias 3)."""
        return self._P.copy()

    def update_imu(
        self,
        t_s: float,
        gyro_frd: tuple[float, float, float],
        accel_frd: tuple[float, float, float],
        mag_frd: tuple[float, float, float] | None = None,
        baro_alt_m: float | None = None,
        held: bool | None = None,
    ) -> None:
        """One HIL_SENSOR sample: gyro rad/s, specific force m/s^2, field gauss (all body FRD), baro alt m."""
        if held is not None:
            self._held = bool(held)
        if mag_frd is not None:
            m = self._mag_acc
            m[0] += mag_frd[0]
            m[1] += mag_frd[1]
            m[2] += mag_frd[2]
            m[3] += 1
        if not self._init:
            self._initialise(t_s, gyro_frd, accel_frd, mag_frd)
            return
        dt = t_s - self._t
        self._t = t_s
        if dt <= 0.0:
            return
        if dt > MAX_DT_S:
            dt = MAX_DT_S
        gx, gy, gz = gyro_frd
        fx, fy, fz = accel_frd
        s = self._s
        pr = self._prev
        bx = s[10]
        by = s[11]
        bz = s[12]
        fx -= s[13]
        fy -= s[14]
        fz -= s[15]
        # trapezoidal (mid-point) rate over the interval, bias-corrected
        hx = 0.5 * (gx + pr[0]) - bx
        hy = 0.5 * (gy + pr[1]) - by
        hz = 0.5 * (gz + pr[2]) - bz
        self._rates = (gx - bx, gy - by, gz - bz)
        if self._rigid:
            qw, qx, qy, qz = s[0], s[1], s[2], s[3]
            h = 0.5 * dt
            hx *= h
            hy *= h
            hz *= h
            a2 = hx * hx + hy * hy + hz * hz
            if a2 < 1e-4:
                c = 1.0 - a2 * (0.5 - a2 * (1.0 / 24.0))
                k = 1.0 - a2 * (1.0 / 6.0 - a2 * (1.0 / 120.0))
            else:
                a = math.sqrt(a2)
                c = math.cos(a)
                k = math.sin(a) / a
            hx *= k
            hy *= k
            hz *= k
            # q <- q (x) exp(omega dt / 2): the rotation is in the body frame
            nw = qw * c - qx * hx - qy * hy - qz * hz
            nx = qw * hx + qx * c + qy * hz - qz * hy
            ny = qw * hy - qx * hz + qy * c + qz * hx
            qz = qw * hz + qx * hy - qy * hx + qz * c
            qw, qx, qy = nw, nx, ny
            s[0] = qw
            s[1] = qx
            s[2] = qy
            s[3] = qz
            # specific force to NED: f_w = f + w t + qv x t, t = 2 qv x f
            tx = 2.0 * (qy * fz - qz * fy)
            ty = 2.0 * (qz * fx - qx * fz)
            tz = 2.0 * (qx * fy - qy * fx)
            wx = fx + qw * tx + qy * tz - qz * ty
            wy = fy + qw * ty + qz * tx - qx * tz
            wz = fz + qw * tz + qx * ty - qy * tx
        else:
            e = self._e
            roll = e[0] + hx * dt
            pitch = e[1] + hy * dt
            yaw = e[2] + hz * dt
            e[0] = roll
            e[1] = pitch
            e[2] = yaw
            cr = math.cos(roll)
            sr = math.sin(roll)
            cp = math.cos(pitch)
            sp = math.sin(pitch)
            cy = math.cos(yaw)
            sy = math.sin(yaw)
            y1 = cr * fy - sr * fz
            z1 = sr * fy + cr * fz
            x2 = cp * fx + sp * z1
            wz = cp * z1 - sp * fx
            wx = cy * x2 - sy * y1
            wy = sy * x2 + cy * y1
        # velocity and position, trapezoidal in the world specific force
        ax = 0.5 * (wx + pr[3])
        ay = 0.5 * (wy + pr[4])
        az = 0.5 * (wz + pr[5]) + G_MPS2
        vn = s[4]
        ve = s[5]
        vd = s[6]
        s[7] += (vn + 0.5 * ax * dt) * dt
        s[8] += (ve + 0.5 * ay * dt) * dt
        s[9] += (vd + 0.5 * az * dt) * dt
        s[4] = vn + ax * dt
        s[5] = ve + ay * dt
        s[6] = vd + az * dt
        pr[0] = gx
        pr[1] = gy
        pr[2] = gz
        pr[3] = wx
        pr[4] = wy
        pr[5] = wz
        if baro_alt_m is not None:
            # baro + p_down of the same instant: = offset - dp_down + noise, so it can be averaged
            b = self._baro_acc
            b[0] += baro_alt_m + s[9]
            b[1] += 1
        acc = self._acc
        acc[0] += dt
        acc[1] += wx * dt
        acc[2] += wy * dt
        acc[3] += wz * dt
        acc[4] += fx * dt
        acc[5] += fy * dt
        acc[6] += fz * dt
        acc[7] += gx * dt
        acc[8] += gy * dt
        acc[9] += gz * dt
        acc[10] += 1
        if acc[10] >= self._ndec:
            if self.defer_covariance:
                self._cov_due = True  # run by post_step(), after the caller has used the estimate
            else:
                self._covariance_step()

    def update_truth(self, t_s: float, roll: float, pitch: float, yaw: float, p: float, q: float,
                     r: float, **_ignored) -> None:
        """Ignored: the EKF estimates from the sensors alone (the truth goes to the flight log)."""

    def post_step(self) -> None:
        """The deferred covariance step and low-rate updates (``defer_covariance``): the control loop calls
        this after its reply is sent, so the slow part of the filter is off the critical path."""
        if self._cov_due:
            self._cov_due = False
            self._covariance_step()

    def update_gps(
        self,
        t_s: float,
        pos_ned_m: tuple[float, float, float],
        vel_ned_m_s: tuple[float, float, float] | None,
    ) -> None:
        """One GPS fix: position (m, NED, relative to the first fix) and velocity (m/s, NED) at time t_s.

        ``t_s`` is on the IMU clock; a fix stamped up to about 0.6 s in the past is compared with the state
        of that time. Pass ``vel_ned_m_s=None`` for a position-only fix (e.g. a clamped HIL_GPS velocity).
        """
        if not self._init:
            return
        z_p = np.array(pos_ned_m, dtype=float)
        z_v = None if vel_ned_m_s is None else np.array(vel_ned_m_s, dtype=float)
        if not np.all(np.isfinite(z_p)):
            return
        if z_v is not None and not (np.all(np.isfinite(z_v)) and np.all(np.abs(z_v) < self._gps_vel_limit)):
            z_v = None  # not finite, or at the HIL_GPS int16 cm/s limit (clamped): position only
        lost = self._gps_init and self._t - self._gps_t > self._gps_timeout_s
        self._gps_t = self._t
        if lost:  # back after an outage: the dead-reckoned position and velocity are not compared, but reset
            self.gps_regained += 1
            self._gps_init = False
        if not self._gps_init:
            self._gps_init = True
            self._reset_block(7, z_p, self._gps_pos_var)
            self._rebase_baro()  # against the height the fix gives
            if z_v is not None and not self._held:
                self._reset_block(4, z_v, self._gps_vel_var)
            self._gps_vel_ok_t = self._gps_pos_ok_t = self._t
            return
        v_then, p_then = self._state_at(t_s)
        d = np.diag(self._P)
        nu_p = z_p - p_then
        rp = float(np.max(np.abs(nu_p) / np.sqrt(d[6:9] + self._gps_pos_var)))
        self._ratios["gps_pos"] = rp
        ok_p = rp <= self._gate
        if ok_p:
            self._gps_pos_ok_t = self._t
        elif self._t - self._gps_pos_ok_t > self._gps_reset_s:
            self._reset_block(7, z_p + (np.array(self._s[7:10]) - p_then), self._gps_pos_var)
            self._gps_pos_ok_t = self._t
            self._rebase_baro()
        ok_v = False
        if z_v is not None:
            nu_v = z_v - v_then
            rv = float(np.max(np.abs(nu_v) / np.sqrt(d[3:6] + self._gps_vel_var)))
            self._ratios["gps_vel"] = rv
            ok_v = rv <= self._gate
            if ok_v:
                self._gps_vel_ok_t = self._t
            elif self._t - self._gps_vel_ok_t > self._gps_reset_s:
                self._reset_block(4, z_v + (np.array(self._s[4:7]) - v_then), self._gps_vel_var)
                self._gps_vel_ok_t = self._t
        if ok_v and ok_p:
            r = np.array((self._gps_vel_var,) * 3 + (self._gps_pos_var,) * 3)
            self._fuse_direct(3, np.concatenate((nu_v, nu_p)), r)
        elif ok_v:
            self._fuse_direct(3, nu_v, np.full(3, self._gps_vel_var))
        elif ok_p:
            self._fuse_direct(6, nu_p, np.full(3, self._gps_pos_var))

    # ------------------------------------------------------------------ internals

    def _initialise(self, t_s, gyro_frd, accel_frd, mag_frd) -> None:
        """First sample: tilt from the accelerometer (as if at rest), heading from the field if present."""
        roll, pitch = _tilt_from_accel(*accel_frd)
        yaw = 0.0
        if mag_frd is not None:
            yaw = _wrap(self._mag_heading_ref - _level_heading(roll, pitch, *mag_frd))
            self._yaw_init = True
            self._mag_seen = True
        self._set_attitude(roll, pitch, yaw)
        self._t = self._t0 = float(t_s)
        self._mag_ok_t = self._baro_ok_t = self._t
        self._prev[0:3] = [float(g) for g in gyro_frd]
        R = euler_to_dcm(roll, pitch, yaw)
        self._prev[3:6] = (R @ np.asarray(accel_frd, dtype=float)).tolist()
        n = self._n
        P = np.zeros((n, n))
        P[0, 0] = P[1, 1] = 0.1**2
        P[2, 2] = 0.2**2 if self._yaw_init else math.pi**2
        P[3:6, 3:6] = np.eye(3) * (0.1**2 if self._held else 1.0)
        P[6:9, 6:9] = np.eye(3) * 1.0
        P[9:12, 9:12] = np.eye(3) * 0.02**2
        if self._accel_bias:
            P[12:15, 12:15] = np.eye(3) * self._accel_bias_var
        self._P = P
        self._mag_acc[:] = [0.0, 0.0, 0.0, 0]
        self._baro_acc[:] = [0.0, 0]
        self._init = True
        self._update_stds()

    def _set_attitude(self, roll: float, pitch: float, yaw: float) -> None:
        if self._rigid:
            self._s[0:4] = euler_to_quat(roll, pitch, yaw)
        else:
            self._e[:] = [roll, pitch, yaw]

    def _dcm(self) -> np.ndarray:
        if self._rigid:
            return quat_to_dcm(*self._s[0:4])
        return euler_to_dcm(*self._e)

    def _covariance_step(self) -> None:
        """Propagate P over the accumulated interval, then the low-rate updates and the GPS history."""
        acc = self._acc
        T = acc[0]
        dvw = acc[1:4]
        dvb = acc[4:7]
        dth = acc[7:10]
        acc[:] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0]
        s = self._s
        if self._rigid:
            # renormalise the quaternion (the per-sample exponential keeps it unit to rounding)
            qw, qx, qy, qz = s[0:4]
            k = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            s[0:4] = [qw * k, qx * k, qy * k, qz * k]
        Phi = self._Phi
        if self._rigid:
            # d(dtheta)/dt = -R dbg ; d(dv)/dt = -[R f]x dtheta - R dba. Written element by element, with the
            # same operations (and signed zeros) as -[dvw]x, -0.5 T [dvw]x and -T R on arrays, so P is the same
            # to the bit as built from temporary arrays
            r = _dcm_quat(s[0], s[1], s[2], s[3])
            x, y, z = dvw
            c = -0.5 * T
            Phi[3, 0], Phi[3, 1], Phi[3, 2] = -0.0, z, -y
            Phi[4, 0], Phi[4, 1], Phi[4, 2] = -z, -0.0, x
            Phi[5, 0], Phi[5, 1], Phi[5, 2] = y, -x, -0.0
            Phi[6, 0], Phi[6, 1], Phi[6, 2] = c * 0.0, c * -z, c * y
            Phi[7, 0], Phi[7, 1], Phi[7, 2] = c * z, c * 0.0, c * -x
            Phi[8, 0], Phi[8, 1], Phi[8, 2] = c * -y, c * x, c * 0.0
            m = -T
            Phi[0, 9], Phi[0, 10], Phi[0, 11] = m * r[0], m * r[1], m * r[2]
            Phi[1, 9], Phi[1, 10], Phi[1, 11] = m * r[3], m * r[4], m * r[5]
            Phi[2, 9], Phi[2, 10], Phi[2, 11] = m * r[6], m * r[7], m * r[8]
            R = None  # as an array only where one is needed (held, accelerometer bias)
            if self._held or self._accel_bias:
                R = np.array(r).reshape(3, 3)
        else:
            # d(de)/dt = -dbg ; d(dv)/dt = d(R(e) f)/de de - R dba
            R = self._dcm()
            roll, pitch, _ = self._e
            cr, sr = math.cos(roll), math.sin(roll)
            J = np.empty((3, 3))
            J[:, 0] = R @ np.array((0.0, -dvb[2], dvb[1]))  # R (ex x dv_b)
            uy, uz = cr, -sr  # u = Rx(roll)^T ey = (0, cos, -sin): d R / d pitch = R [u]x
            J[:, 1] = R @ np.array((uy * dvb[2] - uz * dvb[1], uz * dvb[0], -uy * dvb[0]))
            J[:, 2] = (-dvw[1], dvw[0], 0.0)  # ez x dv_w
            Phi[3:6, 0:3] = J
            Phi[6:9, 0:3] = 0.5 * T * J
            Phi[0, 9] = Phi[1, 10] = Phi[2, 11] = -T
        Phi[6, 3] = Phi[7, 4] = Phi[8, 5] = T
        if self._accel_bias:
            Phi[3:6, 12:15] = -T * R
            Phi[6:9, 12:15] = -0.5 * T * T * R
        P = self._P
        np.matmul(Phi, P, out=self._PhiP)
        np.matmul(self._PhiP, Phi.T, out=P)  # Phi P Phi^T, in place (P is the filter's own array)
        P.flat[:: self._n + 1] += np.multiply(self._qd, T, out=self._qdT)
        self._steps += 1
        if self._held and T > 0.0:
            self._fuse_held(R, T, dvb, dth)
        m = self._mag_acc
        if m[3]:
            # the mean field is the field at mid-interval: rotate it on by half the interval's delta angle,
            # m(end) = m(mid) - 0.5 dtheta x m(mid): a world-fixed vector moves as -omega x m in the body
            k = 1.0 / m[3]
            mx, my, mz = m[0] * k, m[1] * k, m[2] * k
            ax, ay, az = (0.5 * (dth[0] - s[10] * T), 0.5 * (dth[1] - s[11] * T), 0.5 * (dth[2] - s[12] * T))
            if not self._rigid:  # Euler-angle increments -> body rotation vector, R^T [R ex, Rz ey, ez] de
                ax, ay, az = (R.T @ (self._psi(R) @ np.array((ax, ay, az)))).tolist()
            self._fuse_mag(mx - (ay * mz - az * my), my - (az * mx - ax * mz), mz - (ax * my - ay * mx), m[3])
            m[:] = [0.0, 0.0, 0.0, 0]
        b = self._baro_acc
        if b[1] and self._steps % 10 == 0:
            self._fuse_baro(b[0] / b[1])
            b[:] = [0.0, 0]
        self._hist.append((self._t, *s[4:10]))
        self._update_stds()

    def _update_stds(self) -> None:
        P = self._P
        self._tilt_std = math.sqrt(max(P.item(0, 0) + P.item(1, 1), 0.0))
        self._yaw_std = math.sqrt(max(P.item(2, 2), 0.0))
        b9, b10, b11 = P.item(9, 9), P.item(10, 10), P.item(11, 11)
        big = max(b9, b10, b11) if b9 == b9 and b10 == b10 and b11 == b11 else math.nan  # NaN wins, as in numpy
        self._bias_std = math.sqrt(max(big, 0.0))
        if not self._aligned and self._init:
            self._aligned = (
                self._t - self._t0 >= self._align_min_s
                and self._tilt_std <= self._align_tilt_std
                and self._mag_seen
                and self._yaw_std <= self._align_yaw_std
                and self._bias_std <= self._align_bias_std
            )

    def _fuse_held(self, R: np.ndarray, T: float, dvb, dth) -> None:
        """Held still: mean specific force = gravity reaction, velocity = 0, mean gyro = bias."""
        n = self._n
        s = self._s
        H = np.zeros((9, n))
        f_pred = R.T @ np.array((0.0, 0.0, -G_MPS2))
        if self._rigid:
            # f = R^T (I - [dtheta]x) w, w = (0, 0, -g)  =>  H = R^T [w]x
            H[0:3, 0:3] = R.T @ _skew(0.0, 0.0, -G_MPS2)
        else:
            roll = self._e[0]
            u = np.array((0.0, math.cos(roll), -math.sin(roll)))
            H[0:3, 0] = -np.cross((1.0, 0.0, 0.0), f_pred)
            H[0:3, 1] = -np.cross(u, f_pred)
        if self._accel_bias:
            H[0:3, 12:15] = np.eye(3)
            f_pred = f_pred + np.array(s[13:16])
        H[3:6, 3:6] = np.eye(3)
        H[6:9, 9:12] = np.eye(3)
        f_mean = np.array(dvb) / T + np.array(s[13:16])  # dvb was accumulated bias-corrected
        nu = np.concatenate((f_mean - f_pred, -np.array(s[4:7]), np.array(dth) / T - np.array(s[10:13])))
        # mean-of-interval noise: density / sqrt(T); the accelerometer term is inflated (x2, floor
        # 0.02 m/s^2) because the same samples also drive the zero-velocity update
        sa = max(2.0 * self._accel_noise / math.sqrt(T), 0.02)
        sg = self._gyro_noise / math.sqrt(T)
        r = np.array((sa * sa,) * 3 + (0.01**2,) * 3 + (sg * sg,) * 3)
        self._fuse(H, nu, r)

    def _fuse_mag(self, mx: float, my: float, mz: float, count: int) -> None:
        """Heading: the mean field, projected to NED, must have no component across the magnetic meridian.

        With ``m_w = R m_b`` and ``e`` the horizontal unit vector 90 deg east of the declination, the
        measurement is ``y = e . m_w`` (0 when the attitude is right). Exactly linearised in the world-frame
        rotation error, ``y = -(m_w x e) . dtheta``: mostly heading, plus the tilt about the meridian that a
        tilt-compensated heading would silently mix in. One scalar, so the field's magnitude and dip
        (inclination) never need to be known.
        """
        R = self._dcm()
        mwx, mwy, mwz = (R @ np.array((mx, my, mz))).tolist()
        h_norm = math.hypot(mwx, mwy)
        if h_norm < 0.1 * math.sqrt(h_norm * h_norm + mwz * mwz):
            return  # field almost vertical: no heading information
        self._mag_seen = True
        dec = self._mag_heading_ref
        if not self._yaw_init:
            self._yaw_init = True
            self._rotate_yaw(_wrap(dec - math.atan2(mwy, mwx)))
            P = self._P
            P[2, :] = 0.0
            P[:, 2] = 0.0
            P[2, 2] = 0.2**2
            return
        ce, se = math.cos(dec), math.sin(dec)
        y = ce * mwy - se * mwx
        h = self._h_mag  # zero but for its first three, written here
        if self._rigid:
            h[0], h[1], h[2] = mwz * ce, mwz * se, -(mwx * ce + mwy * se)
        else:
            hw = np.array((mwz * ce, mwz * se, -(mwx * ce + mwy * se)))
            h[0:3] = hw @ self._psi(R)  # Euler-angle errors to the world rotation error
        sig = max(self._mag_std / math.sqrt(count), 5e-4)  # gauss; floor for averaging over a rotation
        if self._fuse_scalar(h, y, sig * sig, "mag"):
            self._mag_ok_t = self._t
        elif self._t - self._mag_ok_t > self._mag_reset_s:
            self._yaw_init = False  # rejected for too long: the next mean field resets the heading
            self._mag_ok_t = self._t

    def _psi(self, R: np.ndarray) -> np.ndarray:
        """Paper kinematics: the world rotation vector of Euler increments, dtheta = [R ex, Rz ey, ez] de."""
        cy, sy = math.cos(self._e[2]), math.sin(self._e[2])
        return np.array(((R[0, 0], -sy, 0.0), (R[1, 0], cy, 0.0), (R[2, 0], 0.0, 1.0)))

    def _rotate_yaw(self, d_yaw: float) -> None:
        """Rotate the attitude about world down by d_yaw (rad)."""
        if self._rigid:
            c, sn = math.cos(0.5 * d_yaw), math.sin(0.5 * d_yaw)
            qw, qx, qy, qz = self._s[0:4]
            self._s[0:4] = [c * qw - sn * qz, c * qx - sn * qy, c * qy + sn * qx, c * qz + sn * qw]
        else:
            self._e[2] += d_yaw

    def _rebase_baro(self) -> None:
        """The position was set from a GPS fix: the baro offset is taken again, from samples after it only
        (a mean over samples from before would carry the old height into the offset)."""
        self._baro_offset = None
        self._baro_acc[:] = [0.0, 0]

    def _fuse_baro(self, alt_plus_pd_m: float) -> None:
        """Baro height: mean of (baro altitude + p_down) over the samples, against the offset (first mean).

        The noise is that of one sample (baro errors are correlated in time, averaging does not shrink them).
        """
        if self._baro_offset is None:
            self._baro_offset = alt_plus_pd_m
            return
        h = np.zeros(self._n)
        h[8] = -1.0
        nu = alt_plus_pd_m - self._baro_offset
        if self._fuse_scalar(h, nu, self._baro_var, "baro"):
            self._baro_ok_t = self._t
        elif self._t - self._baro_ok_t > self._gps_reset_s:
            self._baro_offset = None  # rejected for too long: take the offset again
            self._baro_ok_t = self._t

    def _fuse_scalar(self, h: np.ndarray, nu: float, r: float, name: str) -> bool:
        """One scalar measurement ``nu = h . dx + noise(r)``, gated; returns whether it was fused."""
        P = self._P
        Ph = P @ h
        S = float(h @ Ph) + r
        ratio = abs(nu) / math.sqrt(S)
        self._ratios[name] = ratio
        if ratio > self._gate:
            return False
        K = Ph / S
        np.subtract(P, np.multiply.outer(K, Ph, out=self._outer), out=P)  # P - K Ph^T, in place
        self._inject(K * nu)
        return True

    def _fuse_direct(self, i0: int, nu: np.ndarray, r: np.ndarray) -> None:
        """States i0..i0+m-1 observed directly with variances r."""
        m = nu.shape[0]
        P = self._P
        PHt = P[:, i0:i0 + m]
        S = PHt[i0:i0 + m, :] + np.diag(r)
        K = np.linalg.solve(S, PHt.T).T
        P = P - K @ PHt.T
        self._P = 0.5 * (P + P.T)
        self._inject(K @ nu)

    def _fuse(self, H: np.ndarray, nu: np.ndarray, r: np.ndarray) -> None:
        P = self._P
        PHt = P @ H.T
        S = H @ PHt + np.diag(r)
        K = np.linalg.solve(S, PHt.T).T
        P = P - K @ PHt.T
        self._P = 0.5 * (P + P.T)
        self._inject(K @ nu)

    def _inject(self, dx: np.ndarray) -> None:
        """Add the error estimate to the nominal state (the error mean is then zero again)."""
        d = dx.tolist()
        s = self._s
        if self._rigid:
            x, y, z = d[0], d[1], d[2]
            a = math.sqrt(x * x + y * y + z * z)
            c = math.cos(0.5 * a)
            k = 0.5 if a < 1e-9 else math.sin(0.5 * a) / a
            x *= k
            y *= k
            z *= k
            qw, qx, qy, qz = s[0:4]
            # q <- exp(dtheta) (x) q: the error is in the world frame
            nw = c * qw - x * qx - y * qy - z * qz
            nx = c * qx + x * qw + y * qz - z * qy
            ny = c * qy - x * qz + y * qw + z * qx
            nz = c * qz + x * qy - y * qx + z * qw
            k = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            s[0:4] = [nw * k, nx * k, ny * k, nz * k]
        else:
            e = self._e
            e[0] += d[0]
            e[1] += d[1]
            e[2] += d[2]
        for i in range(3, self._n):
            s[i + 1] += d[i]

    def _reset_block(self, i_state: int, value: np.ndarray, var: float) -> None:
        """Set v (i_state 4) or p (7) to a measurement; its covariance to var, decorrelated."""
        self._s[i_state:i_state + 3] = [float(x) for x in value]
        j = i_state - 1
        P = self._P
        P[j:j + 3, :] = 0.0
        P[:, j:j + 3] = 0.0
        P[j:j + 3, j:j + 3] = np.eye(3) * var

    def _state_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Nominal v, p at t_s (interpolated in the covariance-step history), or now if t_s is recent."""
        s = self._s
        now_v = np.array(s[4:7])
        now_p = np.array(s[7:10])
        hist = self._hist
        if not hist or t_s >= self._t - 1e-6 or t_s < hist[0][0]:
            return now_v, now_p
        later = (self._t, *s[4:10])
        for entry in reversed(hist):
            if entry[0] <= t_s:
                span = later[0] - entry[0]
                w = 0.0 if span <= 0.0 else (t_s - entry[0]) / span
                x = np.array(entry[1:]) * (1.0 - w) + np.array(later[1:]) * w
                return x[0:3], x[3:6]
            later = entry
        return now_v, now_p
