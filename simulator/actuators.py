"""Fan actuator kernels: command (plus input disturbance, optionally clipped) -> first-order lag -> speed saturation."""

from __future__ import annotations

from simulator.jit import njit


@njit
def saturate(x: float, lo: float, hi: float) -> float:
    """The paper's sat_[lo, hi](x)."""
    if x <= lo:
        return lo
    if x >= hi:
        return hi
    return x


@njit
def effective_command(cmd_rad_s: float, disturbance_rad_s: float, clip: bool, omega_max: float) -> float:
    """What reaches the rotor: the command plus the additive input disturbance, clipped only when asked."""
    c = cmd_rad_s + disturbance_rad_s
    if clip:
        c = saturate(c, 0.0, omega_max)
    return c


@njit
def lag_rate(omega_state: float, cmd_rad_s: float, lag_rad_s: float) -> float:
    """d/dt of the rotor-speed state of lambda/(s + lambda); lambda is the lag's bandwidth in rad/s."""
    return lag_rad_s * (cmd_rad_s - omega_state)


@njit
def fan_thrust(alpha: float, omega_rad_s: float, omega_max: float) -> float:
    """f = alpha * sat_[0, Omega](omega)^2: saturation of the physical speed, never of the command."""
    w = saturate(omega_rad_s, 0.0, omega_max)
    return alpha * w * w
