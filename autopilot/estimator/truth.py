"""Pass-through estimator fed by the simulator's ground truth, with the same ``estimate()`` as the EKF."""

from __future__ import annotations

from autopilot.estimator.ekf import Estimate, euler_to_quat


class TruthEstimator:
    """Returns the last truth sample as the estimate; the sensor methods of the EKF are accepted and ignored.

    Euler angles are passed through unchanged (unwrapped when the simulator's kinematics are the paper's).
    """

    kinematics = "truth"
    defer_covariance = False  # nothing deferred (the attribute of the Estimator protocol)

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the last truth sample."""
        self._est: Estimate | None = None

    def update_truth(
        self,
        t_s: float,
        roll: float,
        pitch: float,
        yaw: float,
        p: float,
        q: float,
        r: float,
        vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
        pos_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Ground truth: Euler angles rad (ZYX, NED / FRD), body rates rad/s (FRD), velocity m/s NED."""
        self._est = Estimate(
            roll, pitch, yaw, euler_to_quat(roll, pitch, yaw), p, q, r, tuple(vel_ned), (0.0, 0.0, 0.0),
            0.0, True, 0.0, tuple(pos_ned), t_s,
        )

    def update_imu(self, t_s: float, gyro_frd, accel_frd, mag_frd=None, baro_alt_m=None, held=None) -> None:
        """Ignored (the truth needs no sensors)."""

    def update_gps(self, t_s: float, pos_ned_m, vel_ned_m_s) -> None:
        """Ignored."""

    def post_step(self) -> None:
        """Nothing deferred: the truth needs no filtering."""

    def set_held(self, held: bool) -> None:
        """Ignored."""

    @property
    def aligned(self) -> bool:
        return self._est is not None

    def alignment_report(self) -> str:
        return "" if self._est is not None else "truth: no ground-truth sample yet"

    def innovation_check(self) -> float:
        return 0.0

    def estimate(self) -> Estimate:
        """The last truth sample (level and at rest before the first one)."""
        if self._est is None:
            return Estimate(0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), 0.0, False)
        return self._est
