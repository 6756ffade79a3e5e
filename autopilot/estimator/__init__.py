"""Attitude and rate estimators of the autopilot: the INS/GPS error-state EKF and a truth pass-through."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from autopilot.estimator.ekf import KINEMATICS, AttitudeEkf, Estimate, euler_to_quat, quat_to_euler
from autopilot.estimator.truth import TruthEstimator


@runtime_checkable
class Estimator(Protocol):
    """What the core asks of an attitude source (:class:`AttitudeEkf`, :class:`TruthEstimator`); angles in
    rad (ZYX, NED / FRD), rates in rad/s (body FRD), times in s. Sensor inputs a source does not use are
    accepted and ignored, so the core never asks which kind it holds."""

    defer_covariance: bool

    def update_imu(self, t_s: float, gyro_frd, accel_frd, mag_frd=None, baro_alt_m=None, held=None) -> None: ...

    def update_gps(self, t_s: float, pos_ned_m, vel_ned_m_s) -> None: ...

    def update_truth(self, t_s: float, roll: float, pitch: float, yaw: float, p: float, q: float,
                     r: float) -> None: ...

    def post_step(self) -> None: ...

    def set_held(self, held: bool) -> None: ...

    @property
    def aligned(self) -> bool: ...

    def alignment_report(self) -> str: ...

    def innovation_check(self) -> float: ...

    def estimate(self) -> Estimate: ...

MODES = ("ekf", "truth")


def make_estimator(mode: str, **kw: Any) -> AttitudeEkf | TruthEstimator:
    """``'ekf'`` -> :class:`AttitudeEkf` (keywords passed on), ``'truth'`` -> :class:`TruthEstimator`."""
    if mode == "ekf":
        return AttitudeEkf(**kw)
    if mode == "truth":
        if kw:
            raise ValueError(f"make_estimator('truth') takes no options, got {', '.join(sorted(kw))}")
        return TruthEstimator()
    raise ValueError(f"estimator mode {mode!r}: accepted {', '.join(MODES)}")


__all__ = [
    "KINEMATICS",
    "MODES",
    "AttitudeEkf",
    "Estimate",
    "Estimator",
    "TruthEstimator",
    "euler_to_quat",
    "make_estimator",
    "quat_to_euler",
]
