"""The comparison PID of the paper for one axis: ``v = -(KP e + KI int e + KD edot)``.

Same discretisation as :mod:`autopilot.control.sac`: ``e = y - r``, ``edot = rate - ref_rate`` (the measured
rate, no numerical differentiation), and the integral is **forward Euler**, ``I[k+1] = I[k] + dt e[k]``, with
``v[k] = -(KP e[k] + KI I[k] + KD edot[k])`` using the integral state before this step.

Bumpless gain changes (:meth:`PidAxis.set_gains`): the integral state is re-set so that ``v`` evaluated with
the last step's ``(e, edot)`` and the integral state the next step will use is unchanged,
``I' = (KP e + KI I + KD edot - KP' e - KD' edot) / KI'``; when the new ``KI`` is 0 the integral is left as
it is and the change is not bumpless. There is no anti-windup (the paper has none).

Bumpless switch from another law (:meth:`PidAxis.start_from`): the axis is reset, then the integral state is
back-calculated so that the next :meth:`PidAxis.update` with the given inputs returns the previous law's last
command: ``I = (-v_prev - KP e - KD edot) / KI`` (the first step uses the integral before its own
integration). When ``KI = 0``, or the result would not be finite or would not reproduce ``v_prev`` to
:data:`~autopilot.control.sac.START_REL_TOL`, the axis is left as reset and the switch is not bumpless.
"""

from __future__ import annotations

import math
from typing import Any

from autopilot.control.sac import START_ABS_TOL, START_REL_TOL, back_calculate_integral, check_dt, check_gain
from protocols.kinds import ControllerKind

#: Table 2 of the paper (the comparison PID uses the filter's gains).
PID_DEFAULTS: dict[str, float] = {"kp": 5.0, "ki": 0.5, "kd": 0.5}

PID_GAIN_NAMES: tuple[str, ...] = ("kp", "ki", "kd")


#: what the record takes of the SAC, absent from the PID (``record_fields``)
_NO_SAC_FIELDS = (None, None, False, None)


class PidAxis:
    """One axis of the comparison PID.

    Parameters
    ----------
    kp, ki, kd : float
        Gains (1/s^2, 1/s^3, 1/s on the angle error), finite and >= 0.
    """

    __slots__ = ("_kp", "_ki", "_kd", "_integral", "_dt", "_e", "_edot", "_used_integral", "_v")

    kind = ControllerKind.PID

    def __init__(self, kp: float = 5.0, ki: float = 0.5, kd: float = 0.5) -> None:
        self._kp = check_gain("kp", kp)
        self._ki = check_gain("ki", ki)
        self._kd = check_gain("kd", kd)
        self._dt = -1.0
        self.reset()

    def gains(self) -> dict[str, float]:
        """Return the current gains as keyword arguments of the constructor."""
        return {"kp": self._kp, "ki": self._ki, "kd": self._kd}

    def set_gains(self, **kw: float) -> None:
        """Change any of ``kp, ki, kd`` while flying, bumpless (see the module docstring).

        All values are checked before any is applied; on a ValueError nothing changes.
        """
        unknown = sorted(set(kw) - set(PID_GAIN_NAMES))
        if unknown:
            raise ValueError(
                f"set_gains: unknown gain(s) {', '.join(unknown)}; accepted: {', '.join(PID_GAIN_NAMES)}"
            )
        new = {name: check_gain(name, kw.get(name, old)) for name, old in self.gains().items()}
        v_old = self._kp * self._e + self._ki * self._integral + self._kd * self._edot
        self._kp, self._ki, self._kd = new["kp"], new["ki"], new["kd"]
        integral = back_calculate_integral(v_old, self._kp, self._ki, self._kd, self._e, self._edot)
        if integral is not None:
            self._integral = integral

    def reset(self) -> None:
        """Return to the initial state: integral 0, snapshot zeroed."""
        self._integral = 0.0
        self._e = self._edot = self._used_integral = self._v = 0.0

    def start_from(
        self,
        v_prev: float,
        angle_rad: float,
        rate_rad_s: float,
        ref_rad: float = 0.0,
        ref_rate_rad_s: float = 0.0,
        dt: float | None = None,
    ) -> bool:
        """Take over from another law: reset, then set the integral so the next step returns ``v_prev``.

        Parameters, return value and errors as :meth:`autopilot.control.sac.SacAxis.start_from`; the switch is
        not bumpless (False, the axis left as reset) when ``ki = 0`` or the inputs or the back-calculated
        integral are not finite.
        """
        if dt is not None:
            self._dt = check_dt(dt)
        self.reset()
        e = angle_rad - ref_rad
        edot = rate_rad_s - ref_rate_rad_s
        integral = back_calculate_integral(-v_prev, self._kp, self._ki, self._kd, e, edot)
        if integral is None:
            return False
        v = -(self._kp * e + self._ki * integral + self._kd * edot)  # as in update
        scale = abs(v_prev) + abs(self._kp * e) + abs(self._kd * edot)
        if not (math.isfinite(v) and abs(v - v_prev) <= START_REL_TOL * scale + START_ABS_TOL):
            return False
        self._integral = integral
        self._e = e
        self._edot = edot
        self._used_integral = integral
        self._v = v
        return True

    def update(
        self,
        dt: float,
        angle_rad: float,
        rate_rad_s: float,
        ref_rad: float = 0.0,
        ref_rate_rad_s: float = 0.0,
    ) -> float:
        """Advance one control period and return the axis command ``v`` (rad/s^2).

        Parameters and errors as :meth:`autopilot.control.sac.SacAxis.update`.
        """
        if dt != self._dt:
            self._dt = check_dt(dt)
        e = angle_rad - ref_rad
        edot = rate_rad_s - ref_rate_rad_s
        integral = self._integral
        v = -(self._kp * e + self._ki * integral + self._kd * edot)
        if not math.isfinite(v):
            raise ValueError(
                f"PidAxis.update: v is {v!r} (angle_rad={angle_rad!r}, rate_rad_s={rate_rad_s!r}, "
                f"ref_rad={ref_rad!r}, ref_rate_rad_s={ref_rate_rad_s!r}, integral={integral!r}); "
                "accepted: finite inputs and states (reset() after a divergence)"
            )
        self._integral = integral + dt * e
        self._e = e
        self._edot = edot
        self._used_integral = integral
        self._v = v
        return v

    def record_fields(self) -> tuple:
        """``(y_a, k, bound_active, k_max)`` as the SAC's: none of them applies to the PID."""
        return _NO_SAC_FIELDS

    def status(self) -> dict[str, Any]:
        """Snapshot of the last step: ``e``, ``edot``, ``integral`` (the state that step used), ``v``,
        and ``k: None`` (no adaptive gain)."""
        return {
            "e": self._e,
            "edot": self._edot,
            "integral": self._used_integral,
            "v": self._v,
            "k": None,
        }
