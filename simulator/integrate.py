"""Fixed-step RK4 over ``derivative(t, x, u, p)``, the input held constant over the step (zero-order hold)."""

from __future__ import annotations

import math

import numpy as np

from simulator.jit import njit
from simulator.models import KIN_PAPER, P_KIN
from simulator.vehicle import N_STATE, QUAT, derivative_into


@njit
def rk4_into(t, x, u, p, dt, out, k1, k2, k3, k4, xt, wr, w, r):
    """One classical fourth-order Runge-Kutta step of ``x`` into ``out`` (which may be ``x`` itself); the
    quaternion is renormalised afterwards. The stages ``k1`` .. ``k4``, the stage state ``xt`` and the room of
    ``vehicle.derivative_into`` (``wr``, ``w``, ``r``) are given: nothing is allocated. Each element is what the
    array expressions ``x + (0.5 * dt) * k1`` .. ``x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)`` make of
    it, the same operations in the same order."""
    derivative_into(t, x, u, p, k1, wr, w, r)
    for i in range(N_STATE):
        xt[i] = x[i] + (0.5 * dt) * k1[i]
    derivative_into(t + 0.5 * dt, xt, u, p, k2, wr, w, r)
    for i in range(N_STATE):
        xt[i] = x[i] + (0.5 * dt) * k2[i]
    derivative_into(t + 0.5 * dt, xt, u, p, k3, wr, w, r)
    for i in range(N_STATE):
        xt[i] = x[i] + dt * k3[i]
    derivative_into(t + dt, xt, u, p, k4, wr, w, r)
    for i in range(N_STATE):
        out[i] = x[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if p[P_KIN] < KIN_PAPER - 0.5:
        n = math.sqrt(out[QUAT] ** 2 + out[QUAT + 1] ** 2 + out[QUAT + 2] ** 2 + out[QUAT + 3] ** 2)
        for i in range(4):
            out[QUAT + i] /= n


@njit
def rk4_step(t, x, u, p, dt):
    """One classical fourth-order Runge-Kutta step (a new state); the quaternion is renormalised afterwards."""
    xn = np.empty(N_STATE)
    rk4_into(t, x, u, p, dt, xn, np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE),
             np.empty(N_STATE), np.empty(6), np.empty(3), np.empty((3, 3)))
    return xn


@njit
def advance(t, x, u, p, dt, substeps):
    """``substeps`` RK4 steps of ``dt / substeps`` (the physics rate a whole multiple of the sensor rate); a new
    state, the room of the steps allocated once."""
    h = dt / substeps
    xn = x.copy()
    k1, k2, k3, k4, xt = (np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE),
                          np.empty(N_STATE))
    wr, w, r = np.empty(6), np.empty(3), np.empty((3, 3))
    for i in range(substeps):
        rk4_into(t + i * h, xn, u, p, h, xn, k1, k2, k3, k4, xt, wr, w, r)
    return xn
