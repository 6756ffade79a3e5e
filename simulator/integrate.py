"""Fixed-step RK4 over ``derivative(t, x, u, p)``, the input held constant over the step (zero-order hold)."""

from __future__ import annotations

import math

from simulator.jit import njit
from simulator.models import KIN_PAPER, P_KIN
from simulator.vehicle import QUAT, derivative


@njit
def rk4_step(t, x, u, p, dt):
    """One classical fourth-order Runge-Kutta step; the quaternion is renormalised afterwards."""
    k1 = derivative(t, x, u, p)
    k2 = derivative(t + 0.5 * dt, x + (0.5 * dt) * k1, u, p)
    k3 = derivative(t + 0.5 * dt, x + (0.5 * dt) * k2, u, p)
    k4 = derivative(t + dt, x + dt * k3, u, p)
    xn = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if p[P_KIN] < KIN_PAPER - 0.5:
        n = math.sqrt(xn[QUAT] ** 2 + xn[QUAT + 1] ** 2 + xn[QUAT + 2] ** 2 + xn[QUAT + 3] ** 2)
        for i in range(4):
            xn[QUAT + i] /= n
    return xn


@njit
def advance(t, x, u, p, dt, substeps):
    """``substeps`` RK4 steps of ``dt / substeps`` (the physics rate a whole multiple of the sensor rate)."""
    h = dt / substeps
    for i in range(substeps):
        x = rk4_step(t + i * h, x, u, p, h)
    return x
