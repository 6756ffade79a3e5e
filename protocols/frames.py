"""The one place where the paper's frame (world z-up, body x forward / y left / z up) meets MAVLink's NED/FRD.

Roll keeps its sign; pitch and yaw change sign; body rates: p stays, q and r change sign;
positions and velocities: north = x, east = -y, down = -z. Fan 0 sits at (+l0, 0), fan 1 at (-a, -b)
and fan 2 at (-a, +b) in the paper's body frame, i.e. fan 1 at (-a, +b) and fan 2 at (-a, -b) in FRD.
"""

from __future__ import annotations

import math


def euler_paper_to_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, -yaw


def euler_ned_to_paper(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, -yaw


def vec_paper_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """World vector (x, y, z-up) -> (north, east, down); also body FLU -> FRD."""
    return x, -y, -z


def vec_ned_to_paper(n: float, e: float, d: float) -> tuple[float, float, float]:
    return n, -e, -d


def quat_paper_to_ned(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """Rotation body->world in the paper's frames to body FRD -> world NED (R' = T R T, T = diag(1,-1,-1))."""
    return w, x, -y, -z


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles to the body->world quaternion (w, x, y, z); valid in either frame pair."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = 2 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
