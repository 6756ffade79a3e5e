"""The paper's vehicle (Appendix A) as a pure right-hand side ``derivative(t, x, u, params)`` in the paper's frame.

Frames: world x, y, z-up; body x forward, y left, z up. Fan 0 at (+l0, 0), fan 1 at (-a, -b), fan 2 at
(-a, +b); fans 1 and 2 tilt about the body y axis by delta_i, their thrust then being
f_i (sin delta_i, 0, cos delta_i). Torque is r x F, which gives the paper's printed rows at zero tilt:
tau_x = -b (f1 - f2), tau_y = -l0 f0 + a (f1 + f2), tau_z = 0.

State ``x`` (float64[19]): position (0:3), velocity (3:6), quaternion body->world w,x,y,z (6:10),
body rates p,q,r (10:13), Euler angles roll,pitch,yaw (13:16, only under the paper's kinematics,
unwrapped), rotor speeds (16:19, the lag states). Input ``u`` (float64[8]): commanded rotor speeds
(0:3, rad/s, unclamped), tilt of fans 1 and 2 (3:5, rad), additive rotor-speed disturbance (5:8).
Parameters ``p`` (``models.VehicleParams.as_array``, its layout in ``models.py``) are the plant's truth; the
last three, ``P_TAU``, are an external body torque (N m, paper's body frame), zero unless a fault
(``simulator/faults/catalogue.py``) puts one there.
"""

from __future__ import annotations

import math

import numpy as np

from simulator.actuators import effective_command, fan_thrust, lag_rate, saturate
from simulator.jit import njit
from simulator.models import (
    P_A,
    P_ALPHA,
    P_B,
    P_CLIP,
    P_DRAG,
    P_G,
    P_IX,
    P_IY,
    P_IZ,
    P_JD,
    P_KIN,
    P_L0,
    P_LAG,
    P_MASS,
    P_OMEGA_MAX,
    P_TAU,
    VehicleParams,
)

# state indices
POS, VEL, QUAT, RATES, EULER, ROTOR = 0, 3, 6, 10, 13, 16
N_STATE = 19
N_INPUT = 8

def fan_positions_flu(params: VehicleParams) -> np.ndarray:
    """Fan positions in the paper's body frame (rows: fan 0, 1, 2)."""
    a, b, l0 = params.arm_a_m, params.arm_b_m, params.arm_l0_m
    return np.array([[l0, 0.0, 0.0], [-a, -b, 0.0], [-a, b, 0.0]])


@njit
def rotor_speeds(x, u, p, out):
    """Physical rotor speeds before saturation: the lag state, or the (effective) command without lag."""
    clip = p[P_CLIP] > 0.5
    for i in range(3):
        if p[P_LAG] > 0.0:
            out[i] = x[ROTOR + i]
        else:
            out[i] = effective_command(u[i], u[5 + i], clip, p[P_OMEGA_MAX])


@njit
def body_wrench(x, u, p, out):
    """Body force (0:3) and torque (3:6) of the fans, paper's body frame; returns the sum of rotor speeds."""
    return body_wrench_into(x, u, p, out, np.empty(3))


@njit
def body_wrench_into(x, u, p, out, w):
    """:func:`body_wrench` with the rotor speeds' room ``w`` (3) given: nothing allocated."""
    rotor_speeds(x, u, p, w)
    om = p[P_OMEGA_MAX]
    f0 = fan_thrust(p[P_ALPHA], w[0], om)
    f1 = fan_thrust(p[P_ALPHA + 1], w[1], om)
    f2 = fan_thrust(p[P_ALPHA + 2], w[2], om)
    s1, c1 = math.sin(u[3]), math.cos(u[3])
    s2, c2 = math.sin(u[4]), math.cos(u[4])
    f1c, f1s, f2c, f2s = f1 * c1, f1 * s1, f2 * c2, f2 * s2
    a, b, l0 = p[P_A], p[P_B], p[P_L0]
    out[0] = f1s + f2s
    out[1] = 0.0
    out[2] = f0 + f1c + f2c
    out[3] = -b * (f1c - f2c)
    out[4] = -l0 * f0 + a * (f1c + f2c)
    out[5] = b * (f1s - f2s)
    return saturate(w[0], 0.0, om) + saturate(w[1], 0.0, om) + saturate(w[2], 0.0, om)


@njit
def rotation_columns(x, p, r):
    """Body->world rotation matrix (3x3, into r) from the quaternion or, under the paper's kinematics, ZYX Euler."""
    if p[P_KIN] > 0.5:
        phi, th, psi = x[EULER], x[EULER + 1], x[EULER + 2]
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(th), math.sin(th)
        cp, sp = math.cos(psi), math.sin(psi)
        r[0, 0] = cp * ct
        r[0, 1] = cp * st * sf - sp * cf
        r[0, 2] = sp * sf + cp * st * cf
        r[1, 0] = sp * ct
        r[1, 1] = sp * st * sf + cp * cf
        r[1, 2] = -cp * sf + sp * st * cf
        r[2, 0] = -st
        r[2, 1] = ct * sf
        r[2, 2] = ct * cf
    else:
        qw, qx, qy, qz = x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]
        r[0, 0] = 1 - 2 * (qy * qy + qz * qz)
        r[0, 1] = 2 * (qx * qy - qw * qz)
        r[0, 2] = 2 * (qx * qz + qw * qy)
        r[1, 0] = 2 * (qx * qy + qw * qz)
        r[1, 1] = 1 - 2 * (qx * qx + qz * qz)
        r[1, 2] = 2 * (qy * qz - qw * qx)
        r[2, 0] = 2 * (qx * qz - qw * qy)
        r[2, 1] = 2 * (qy * qz + qw * qx)
        r[2, 2] = 1 - 2 * (qx * qx + qy * qy)


@njit
def derivative(t, x, u, p):
    """dx/dt of the vehicle: rigid body (or the paper's simplified kinematics), fans, rotor lag."""
    dx = np.empty(N_STATE)
    derivative_into(t, x, u, p, dx, np.empty(6), np.empty(3), np.empty((3, 3)))
    return dx


@njit
def derivative_into(t, x, u, p, dx, wr, w, r):
    """:func:`derivative` into ``dx`` (N_STATE), with the room it works in given: the wrench ``wr`` (6), the
    rotor speeds ``w`` (3), the rotation ``r`` (3x3). Nothing allocated: the integrator calls it four times a
    step, and an allocation in compiled code costs as much as a good part of the arithmetic."""
    dx[:] = 0.0
    wsum = body_wrench_into(x, u, p, wr, w)
    rotation_columns(x, p, r)
    m = p[P_MASS]
    for i in range(3):
        dx[POS + i] = x[VEL + i]
        dx[VEL + i] = (r[i, 0] * wr[0] + r[i, 1] * wr[1] + r[i, 2] * wr[2] - p[P_DRAG] * x[VEL + i]) / m
    dx[VEL + 2] -= p[P_G]
    pr, qr, rr = x[RATES], x[RATES + 1], x[RATES + 2]
    ix, iy, iz, jd = p[P_IX], p[P_IY], p[P_IZ], p[P_JD]
    dx[RATES] = (qr * rr * (iy - iz) + wr[3] + p[P_TAU] - jd * wsum * qr) / ix
    dx[RATES + 1] = (pr * rr * (iz - ix) + wr[4] + p[P_TAU + 1] + jd * wsum * pr) / iy
    dx[RATES + 2] = (pr * qr * (ix - iy) + wr[5] + p[P_TAU + 2]) / iz
    if p[P_KIN] > 0.5:
        dx[EULER] = pr
        dx[EULER + 1] = qr
        dx[EULER + 2] = rr
    else:
        qw, qx, qy, qz = x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]
        dx[QUAT] = 0.5 * (-qx * pr - qy * qr - qz * rr)
        dx[QUAT + 1] = 0.5 * (qw * pr + qy * rr - qz * qr)
        dx[QUAT + 2] = 0.5 * (qw * qr + qz * pr - qx * rr)
        dx[QUAT + 3] = 0.5 * (qw * rr + qx * qr - qy * pr)
    if p[P_LAG] > 0.0:
        clip = p[P_CLIP] > 0.5
        for i in range(3):
            c = effective_command(u[i], u[5 + i], clip, p[P_OMEGA_MAX])
            dx[ROTOR + i] = lag_rate(x[ROTOR + i], c, p[P_LAG])


@njit
def specific_force_body(x, u, p, out):
    """What an accelerometer at the centre of mass reads in flight (paper's body frame): (F_fans + F_drag)/m."""
    wr = np.empty(6)
    body_wrench(x, u, p, wr)
    r = np.empty((3, 3))
    rotation_columns(x, p, r)
    m = p[P_MASS]
    c = p[P_DRAG]
    for i in range(3):
        # drag in world, rotated into body: R^T (-c v)
        d = -c * (r[0, i] * x[VEL] + r[1, i] * x[VEL + 1] + r[2, i] * x[VEL + 2])
        out[i] = (wr[i] + d) / m


def initial_state(
    params: VehicleParams,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    position_m=(0.0, 0.0, 0.0),
    velocity_m_s=(0.0, 0.0, 0.0),
    rates_rad_s=(0.0, 0.0, 0.0),
    rotor_rad_s=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """A state vector from the paper's initial conditions (angles in the paper's frame)."""
    from protocols.frames import euler_to_quat

    x = np.zeros(N_STATE)
    x[POS : POS + 3] = position_m
    x[VEL : VEL + 3] = velocity_m_s
    x[QUAT : QUAT + 4] = euler_to_quat(roll_rad, pitch_rad, yaw_rad)
    x[RATES : RATES + 3] = rates_rad_s
    x[EULER : EULER + 3] = (roll_rad, pitch_rad, yaw_rad)
    x[ROTOR : ROTOR + 3] = rotor_rad_s
    return x
