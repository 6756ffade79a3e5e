"""The outer loops around the paper's attitude controller (not in the paper): height hold through the
vertical axis command ``v_z``, and horizontal velocity hold through the attitude reference. Pure laws in the
paper's frame (z up; body x forward, y left), like the attitude laws beside them."""

from __future__ import annotations

import math

#: The largest vertical acceleration the height hold asks of the decoupled z axis (m/s^2).
V_Z_MAX = 3.0


class HeightHold:
    """PD on the height: ``v_z = (kp (h_ref - h) - kd h_dot)``, limited to +-:data:`V_Z_MAX` and divided by
    the loop gain of the believed ``B D`` (so that the command is an acceleration of the decoupled axis)."""

    __slots__ = ("kp", "kd", "loop_gain")

    def __init__(self, kp: float, kd: float, loop_gain: float) -> None:
        self.kp, self.kd, self.loop_gain = float(kp), float(kd), float(loop_gain)

    def update(self, dt: float, ref_height_m: float, height_m: float, climb_m_s: float) -> float:
        v_z = self.kp * (ref_height_m - height_m) - self.kd * climb_m_s
        return max(-V_Z_MAX, min(V_Z_MAX, v_z)) / max(self.loop_gain, 1e-6)


class VelocityHold:
    """Holds the horizontal velocity at zero through the attitude reference, in the heading frame: pitching
    nose down (theta > 0 in the paper's frame) accelerates forward, rolling right (phi > 0) accelerates to
    the right (-y). The references are limited to +-``max_tilt_rad``."""

    __slots__ = ("kp", "max_tilt_rad")

    def __init__(self, kp: float, max_tilt_rad: float) -> None:
        self.kp, self.max_tilt_rad = float(kp), float(max_tilt_rad)

    def update(self, dt: float, ref_roll: float, ref_pitch: float, yaw: float, vx: float,
               vy: float) -> tuple[float, float]:
        """``(ref_roll, ref_pitch)`` from the operator's reference and the velocity (paper's frame, m/s)."""
        cy, sy = math.cos(yaw), math.sin(yaw)
        fwd = cy * vx + sy * vy
        left = -sy * vx + cy * vy
        lim = self.max_tilt_rad
        return (max(-lim, min(lim, ref_roll + self.kp * left)),
                max(-lim, min(lim, ref_pitch - self.kp * fwd)))
