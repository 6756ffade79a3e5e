"""The vehicle's battery (not in the paper): a LiPo pack of cells in series, drawn by the rotors' electrical
power, and what it reports in BATTERY_STATUS.

**Power.** The vehicle model has thrust coefficients and no torque coefficients (the paper's fans make no
yaw torque of their own), so the electrical power comes from momentum theory on each fan's thrust
``f_i = alpha_i sat(omega_i)^2`` (the simulator's truth, the same thrust the physics applies): the ideal
induced power of a hovering rotor, ``f^1.5 / sqrt(2 rho A)``, over a figure of merit (the rotor's losses)
and a drive efficiency (motor and ESC), plus a constant avionics load::

    P = sum_i f_i^1.5 / (FM eta sqrt(2 rho A)) + P_avionics

``rho`` is the standard atmosphere's density at the start point, taken once. Climb, descent and forward
flight do not change the power (hover power throughout), which is what a SITL battery needs: a load that
follows the thrust.

**Pack.** The open-circuit voltage of a cell against its state of charge is the piecewise-linear curve
:data:`OCV_CURVE` (a typical LiPo cell at rest; the shape matters, not the millivolts), times the cells in
series. Under a load P the pack delivers ``V = Voc - I R`` with ``P = V I``, so
``I = (Voc - sqrt(Voc^2 - 4 R P)) / 2R``. A pack asked for more than it can give (``P > Voc^2 / 4R``) sits
at its maximum-power point, ``I = Voc / 2R``: counted as an overload, the rotors are not slowed for it. The
charge drawn, ``integral of I dt``, lowers the state of charge.

**Empty.** When the charge is used up, the pack's protection cuts it off, latched: the rotor commands are
zero from then on (the fans spin down through their lag, if any) and the vehicle falls. This is the only
way the battery acts on the physics; with the defaults (a pack that hovers for about two hours) it never
happens in a scenario, and a run with and without it is the same run.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

#: Open-circuit voltage of one LiPo cell (V) at states of charge 0, 0.05, 0.1, 0.2, ..., 1 (rest voltage).
OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.00, 3.30), (0.05, 3.50), (0.10, 3.60), (0.20, 3.68), (0.30, 3.73), (0.40, 3.77),
    (0.50, 3.80), (0.60, 3.84), (0.70, 3.90), (0.80, 3.97), (0.90, 4.07), (1.00, 4.20),
)
_OCV_CHARGE = tuple(c for c, _ in OCV_CURVE)
_OCV_VOLTS = tuple(v for _, v in OCV_CURVE)
_OCV_LAST = len(OCV_CURVE) - 1
#: The ideal gas constant of dry air (J/(kg K)), for the density of the standard atmosphere.
R_AIR = 287.05287


@dataclass
class BatteryConfig:
    """The ``[simulator.battery]`` table (every key optional). The defaults are a 12-cell pack of 50 Ah that
    hovers the paper's vehicle (1.1 kW) for about two hours."""

    cells: int = 12  # in series
    capacity_ah: float = 50.0
    resistance_ohm: float = 0.02  # the pack's internal resistance
    initial_charge: float = 1.0  # state of charge at start, (0 .. 1]
    rate_hz: float = 10.0  # BATTERY_STATUS on the simulator link
    rotor_area_m2: float = 0.0314  # disc area of one fan (a 0.2 m duct)
    figure_of_merit: float = 0.7  # the rotor's ideal power over its actual power
    drive_efficiency: float = 0.8  # mechanical power over electrical power (motor and ESC)
    avionics_w: float = 10.0  # drawn whatever the rotors do


class BatteryState(NamedTuple):
    """What the pack reports at a step: voltage under the load (V), current (A), charge drawn (Ah), energy
    drawn (J), state of charge (0 .. 1), and whether it has cut off (empty)."""

    voltage_v: float
    current_a: float
    consumed_ah: float
    energy_j: float
    charge: float
    empty: bool


def cell_ocv(charge: float) -> float:
    """Open-circuit voltage of one cell (V) at state of charge ``charge`` (clipped to 0 .. 1), from OCV_CURVE.

    Called at every integrated step: the clips are conditional expressions, which cost a fraction of the
    builtin ``min`` and ``max`` (the same values, NaN included: it passes through both)."""
    c = 0.0 if charge < 0.0 else charge
    c = 1.0 if c > 1.0 else c
    i = bisect.bisect_right(_OCV_CHARGE, c)  # c in [charge i-1, charge i]
    i = 1 if i < 1 else (_OCV_LAST if i > _OCV_LAST else i)
    c0, c1, v0 = _OCV_CHARGE[i - 1], _OCV_CHARGE[i], _OCV_VOLTS[i - 1]
    return v0 + (_OCV_VOLTS[i] - v0) * (c - c0) / (c1 - c0)


def air_density(pressure_pa: float, temperature_k: float) -> float:
    """Density of dry air (kg/m^3) at a pressure and temperature."""
    return pressure_pa / (R_AIR * temperature_k)


def power_coefficient(cfg: BatteryConfig, density_kg_m3: float) -> float:
    """``k`` of ``P = k sum f_i^1.5``: 1 / (FM eta sqrt(2 rho A)), in W / N^1.5."""
    return 1.0 / (cfg.figure_of_merit * cfg.drive_efficiency * math.sqrt(2.0 * density_kg_m3 * cfg.rotor_area_m2))


class Battery:
    """The pack of one vehicle; :meth:`draw` once per integrated step.

    Parameters
    ----------
    cfg : BatteryConfig
    density_kg_m3 : float
        The air density the rotors work in.
    alpha : (float, float, float)
        The fans' thrust coefficients (the simulator's truth), N s^2/rad^2.
    """

    def __init__(self, cfg: BatteryConfig, density_kg_m3: float, alpha: tuple[float, float, float]) -> None:
        self.cfg = cfg
        k = power_coefficient(cfg, density_kg_m3)
        # f^1.5 = alpha^1.5 omega^3: the power of fan i is c_i omega_i^3
        self._c = tuple(k * a ** 1.5 for a in alpha)
        self._capacity_as = cfg.capacity_ah * 3600.0
        self._r = cfg.resistance_ohm
        self._drawn_as = (1.0 - cfg.initial_charge) * self._capacity_as  # the charge missing at start
        self.consumed_as = 0.0  # charge drawn in this run (A s)
        self.energy_j = 0.0
        self.current_a = 0.0
        self.empty = False
        self.voltage_v = self.open_circuit_v()
        self.overload_steps = 0
        self.min_voltage_v = self.voltage_v
        self.empty_at_s: float | None = None

    @property
    def charge(self) -> float:
        """State of charge, 0 .. 1."""
        c = 1.0 - self._drawn_as / self._capacity_as
        return c if c > 0.0 else 0.0

    def open_circuit_v(self) -> float:
        return self.cfg.cells * cell_ocv(self.charge)

    def power_w(self, omega: tuple[float, float, float]) -> float:
        """The electrical power (W) at rotor speeds ``omega`` (rad/s, already saturated to 0 .. Omega)."""
        c0, c1, c2 = self._c
        w0, w1, w2 = omega
        return c0 * w0 * w0 * w0 + c1 * w1 * w1 * w1 + c2 * w2 * w2 * w2 + self.cfg.avionics_w

    def draw(self, power_w: float, dt: float, t_s: float) -> bool:
        """Deliver ``power_w`` for ``dt`` seconds; True when the pack has just cut off (it is empty)."""
        if self.empty:
            return False
        c = 1.0 - self._drawn_as / self._capacity_as  # open_circuit_v() and charge, written out: once a step
        voc = self.cfg.cells * cell_ocv(c if c > 0.0 else 0.0)
        r = self._r
        if r <= 0.0:
            i = power_w / voc
        else:
            disc = voc * voc - 4.0 * r * power_w
            if disc >= 0.0:
                i = (voc - math.sqrt(disc)) / (2.0 * r)
            else:  # more than the pack can give: at its maximum-power point
                i = voc / (2.0 * r)
                self.overload_steps += 1
        v = voc - i * r
        self.current_a, self.voltage_v = i, v
        if v < self.min_voltage_v:
            self.min_voltage_v = v
        q = i * dt
        self._drawn_as += q
        self.consumed_as += q
        self.energy_j += v * q
        if self._drawn_as >= self._capacity_as:
            self.empty, self.empty_at_s = True, t_s
            self.current_a, self.voltage_v = 0.0, self.open_circuit_v()  # cut off: no load, at rest
            return True
        return False

    def state(self) -> BatteryState:
        return BatteryState(self.voltage_v, self.current_a, self.consumed_as / 3600.0, self.energy_j, self.charge,
                            self.empty)

    def summary(self) -> dict:
        """For ``simulator.json``: what the run drew from the pack."""
        return {"charge_end": self.charge, "consumed_ah": self.consumed_as / 3600.0,
                "energy_wh": self.energy_j / 3600.0, "min_voltage_v": self.min_voltage_v,
                "overload_steps": self.overload_steps, "empty_at_s": self.empty_at_s}
