"""Attitude and rate estimators of the autopilot: the INS/GPS error-state EKF and a truth pass-through."""

from __future__ import annotations

from typing import Any

from autopilot.estimator.ekf import KINEMATICS, AttitudeEkf, Estimate, euler_to_quat, quat_to_euler
from autopilot.estimator.truth import TruthEstimator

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
    "TruthEstimator",
    "euler_to_quat",
    "make_estimator",
    "quat_to_euler",
]
