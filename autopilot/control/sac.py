"""The paper's proposed attitude law, one axis: simple adaptive control with in-the-loop filter and PFC.

Kumon et al. (IFAC 2011), Section 3, one axis of the decoupled double integrator ``y'' = v``:

- in-the-loop filter ``F(s) = KP + KI/s + KD s`` on the error ``e = y - r``; the ``s`` term is taken from the
  measured rate, ``edot = rate - ref_rate`` (no numerical differentiation);
- parallel feedforward compensator ``G_PFC = q/(s + p)`` driven by the command ``v``;
- augmented output ``y_a = F(s) e + G_PFC v`` and command ``v = -K y_a``;
- adaptive gain ``dK/dt = gamma y_a^2 - sigma K``.

Discretisation (one call of :meth:`SacAxis.update` is one control period ``dt``), in this order:

1. ``y_a[k] = KP e[k] + KI I[k] + KD edot[k] + y_pfc[k]``, where ``I[k]`` and ``y_pfc[k]`` are the states
   *before* this step (so ``y_a`` has direct feedthrough only through ``KP`` and ``KD``);
2. ``v[k] = -K[k] y_a[k]``;
3. integral, **forward Euler**: ``I[k+1] = I[k] + dt e[k]`` (the same rule as
   :class:`~autopilot.control.pid.PidAxis` and the closed-loop model in :mod:`autopilot.control.stability`);
4. PFC, exact zero-order-hold: ``y_pfc[k+1] = exp(-p dt) y_pfc[k] + q/p (1 - exp(-p dt)) v[k]``
   (``q dt`` in place of ``q/p (1 - exp(-p dt))`` when ``p = 0``);
5. adaptive gain, explicit (forward) Euler: ``K[k+1] = K[k] + dt (gamma y_a[k]^2 - sigma K[k])``, with no
   ``gamma`` term while ``|y_a[k]| < dead_zone``, then clipped to ``[0, k_max]``; ``bound_active`` is true
   for a step in which the clip acted.

Bumpless gain changes (:meth:`SacAxis.set_gains`): after the new gains are in place the integral state is
re-set so that the filter output ``KP e + KI I + KD edot``, evaluated with the last step's ``(e, edot)``
and the integral state the next step will use, is the same as with the old gains:
``I' = (KP e + KI I + KD edot - KP' e - KD' edot) / KI'``. The PFC state and ``K`` are not touched, so
``y_a`` (and ``v = -K y_a``) computed from the last ``(e, edot)`` is continuous across the change. When the
new ``KI`` is 0 the integral cannot absorb the change, is left as it is, and the change is not bumpless.
Changing ``k0`` only affects :meth:`SacAxis.reset`; changing ``k_max`` below the current ``K`` clips ``K``.
There is no integrator anti-windup (the paper has none).

The bound in flight (:meth:`SacAxis.set_k_bound`: a host that holds the loop up, a limit cycle,
``autopilot/control/gain_bound.py``) clips ``K`` too, and keeps the adapted ``K`` aside: when the bound rises, ``K``
returns to the lower of the kept ``K`` and the new bound, ramped over :data:`K_RAMP_S` (the adaptation goes
on meanwhile and may take it there sooner). In the hover's dead zone ``K`` would not adapt back up by
itself: without the kept value the law would fly on at the bound of the worst moment.

Bumpless switch from another law (:meth:`SacAxis.start_from`): the axis is reset (``K = min(k0, k_max)``, PFC
state 0), then the integral state is back-calculated so that the next :meth:`SacAxis.update` with the given
inputs returns the previous law's last command ``v_prev``. Step 1 uses the states before the step, so the
integral the first step uses is the one set here: ``I = (-v_prev / K - KP e - KD edot - y_pfc) / KI`` with
``y_pfc = 0``. ``K`` restarting at ``K(0)`` and the PFC at 0 are not bumpless in themselves (later steps adapt
``K`` and drive the PFC from there); only the first output is matched, and the integral then carries the
difference between the two laws, which unwinds on the slow time scale ``KP/KI``. When ``KI = 0`` or ``K = 0``,
or the integral would not be finite or would not reproduce ``v_prev`` to ``START_REL_TOL`` (relative, with
the floor ``START_ABS_TOL``), the axis is left as reset and the switch is not bumpless.

Frame: the paper's (roll ``phi``, pitch ``theta``, z up); converting from body FRD / NED is the caller's job.
"""

from __future__ import annotations

import math
from typing import Any

from protocols.kinds import ControllerKind

#: Seconds over which K returns to its kept value when the bound in flight rises again
K_RAMP_S = 1.0


def check_gain(name: str, value: object, *, allow_inf: bool = False, positive: bool = False) -> float:
    """Return ``value`` as a float after checking it is a real number, non-negative and finite.

    Parameters
    ----------
    name : str
        Argument name, used in the error message.
    value : object
        The value to check.
    allow_inf : bool
        Accept ``+inf`` (used for bounds meaning "no bound").
    positive : bool
        Require ``value > 0`` instead of ``value >= 0``.

    Raises
    ------
    ValueError
        Naming the argument, the bad value and what is accepted.
    """
    relation = "> 0" if positive else ">= 0"
    accepted = f"a finite number {relation}" + (" or inf" if allow_inf else "")
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"{name}: {value!r} is not a number; accepted: {accepted}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {value!r} is not a number; accepted: {accepted}") from None
    if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
        raise ValueError(f"{name}: {x!r} is not accepted; accepted: {accepted}")
    if x < 0.0 or (positive and x == 0.0):
        raise ValueError(f"{name}: {x!r} is out of range; accepted: {accepted}")
    return x


def check_dt(dt: float) -> float:
    """Return ``dt`` (s) as a float after checking it is finite and positive."""
    try:
        x = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt: {dt!r} is not a number; accepted: a finite time step > 0 s") from None
    if not (x > 0.0 and math.isfinite(x)):
        raise ValueError(f"dt: {x!r} is not accepted; accepted: a finite time step > 0 s")
    return x


#: Relative tolerance to which :meth:`SacAxis.start_from` and :meth:`PidAxis.start_from
#: <autopilot.control.pid.PidAxis.start_from>` must reproduce ``v_prev`` to report a bumpless start
#: (relative to ``|v_prev|`` plus the magnitudes of the proportional and derivative terms).
START_REL_TOL = 1e-9
#: Absolute floor of that tolerance (rad/s^2), so that rounding of subnormal numbers is not taken for a jump.
START_ABS_TOL = 1e-300


def back_calculate_integral(target: float, kp: float, ki: float, kd: float, e: float, edot: float) -> float | None:
    """The integral state ``I`` with ``kp e + ki I + kd edot == target`` (to rounding), for bumpless transfer.

    Parameters
    ----------
    target : float
        The wanted value of the PID expression (the filter output of SAC, ``-v`` of the PID).
    kp, ki, kd : float
        Gains.
    e, edot : float
        Error (rad) and its rate (rad/s).

    Returns
    -------
    float or None
        ``I = (target - kp e - kd edot) / ki``, or ``None`` when ``ki`` is not positive (the integral cannot
        absorb the difference) or the result is not finite.
    """
    if not ki > 0.0:
        return None
    integral = (target - kp * e - kd * edot) / ki
    return integral if math.isfinite(integral) else None


#: Table 2 of the paper.
SAC_DEFAULTS: dict[str, float] = {
    "kp": 5.0,
    "ki": 0.5,
    "kd": 0.5,
    "gamma": 1000.0,
    "sigma": 1e-3,
    "k0": 50.0,
    "pfc_q": 0.1,
    "pfc_p": 10.0,
}

SAC_GAIN_NAMES: tuple[str, ...] = (
    "kp",
    "ki",
    "kd",
    "gamma",
    "sigma",
    "k0",
    "pfc_q",
    "pfc_p",
    "k_max",
    "dead_zone",
)


def pfc_coefficients(dt: float, pfc_q: float, pfc_p: float) -> tuple[float, float]:
    """Zero-order-hold discretisation of ``G_PFC = q/(s + p)``.

    Parameters
    ----------
    dt : float
        Sample period (s), > 0.
    pfc_q, pfc_p : float
        PFC gain ``q`` and pole ``p`` (1/s), both >= 0.

    Returns
    -------
    (a, b) : tuple of float
        ``y_pfc[k+1] = a y_pfc[k] + b v[k]`` with ``a = exp(-p dt)`` and ``b = q/p (1 - a)``
        (``b = q dt`` when ``p = 0``).
    """
    a = math.exp(-pfc_p * dt)
    if pfc_p > 0.0:
        b = pfc_q / pfc_p * -math.expm1(-pfc_p * dt)
    else:
        b = pfc_q * dt
    return a, b


class Pfc:
    """The parallel feedforward compensator ``q/(s + p)`` on its own, discretised exactly (ZOH).

    Parameters
    ----------
    pfc_q, pfc_p : float
        Gain ``q`` and pole ``p`` (1/s), both finite and >= 0.
    """

    __slots__ = ("_q", "_p", "_y", "_dt", "_a", "_b")

    def __init__(self, pfc_q: float = 0.1, pfc_p: float = 10.0) -> None:
        self._q = check_gain("pfc_q", pfc_q)
        self._p = check_gain("pfc_p", pfc_p)
        self._y = 0.0
        self._dt = -1.0
        self._a = self._b = 0.0

    @property
    def y(self) -> float:
        """The current output (the state, before the next input is applied)."""
        return self._y

    def reset(self) -> None:
        """Return the output to 0."""
        self._y = 0.0

    def update(self, dt: float, v: float) -> float:
        """Return the output before this step, then advance the state by ``dt`` with input ``v`` held."""
        if dt != self._dt:
            self._dt = check_dt(dt)
            self._a, self._b = pfc_coefficients(self._dt, self._q, self._p)
        y = self._y
        self._y = self._a * y + self._b * v
        return y


class SacAxis:
    """One axis of the simple adaptive controller with in-the-loop PID filter and first-order PFC.

    Parameters
    ----------
    kp, ki, kd : float
        Filter gains ``F(s) = kp + ki/s + kd s`` (1, 1/s, s), finite and >= 0.
    gamma : float
        Adaptation gain ``gamma``, finite and >= 0.
    sigma : float
        Leakage ``sigma`` (1/s), finite and >= 0.
    k0 : float
        Initial adaptive gain ``K(0)``, finite and >= 0 (clipped to ``k_max``).
    pfc_q, pfc_p : float
        PFC ``q/(s + p)``, finite and >= 0.
    k_max : float
        Upper bound of ``K``, > 0 (``inf``: no bound).
    dead_zone : float
        No ``gamma`` term while ``|y_a| < dead_zone``; finite and >= 0 (0: no dead zone).

    Notes
    -----
    The discretisation and the bumpless-transfer rule are documented in the module docstring.
    """

    __slots__ = (
        "_kp",
        "_ki",
        "_kd",
        "_gamma",
        "_sigma",
        "_k0",
        "_q",
        "_p",
        "_k_max",
        "_dead_zone",
        "_integral",
        "_y_pfc",
        "_k",
        "_dt",
        "_pfc_a",
        "_pfc_b",
        "_e",
        "_edot",
        "_used_integral",
        "_used_y_pfc",
        "_y_a",
        "_used_k",
        "_v",
        "_bound_active",
        "_k_kept",
        "_ramp_to",
        "_ramp_rate",
    )

    kind = ControllerKind.SAC

    def __init__(
        self,
        kp: float = 5.0,
        ki: float = 0.5,
        kd: float = 0.5,
        gamma: float = 1000.0,
        sigma: float = 1e-3,
        k0: float = 50.0,
        pfc_q: float = 0.1,
        pfc_p: float = 10.0,
        k_max: float = math.inf,
        dead_zone: float = 0.0,
    ) -> None:
        gains = _check_sac_gains(
            {
                "kp": kp,
                "ki": ki,
                "kd": kd,
                "gamma": gamma,
                "sigma": sigma,
                "k0": k0,
                "pfc_q": pfc_q,
                "pfc_p": pfc_p,
                "k_max": k_max,
                "dead_zone": dead_zone,
            }
        )
        self._assign(gains)
        self._dt = -1.0
        self._pfc_a = self._pfc_b = 0.0
        self.reset()

    # -- configuration -------------------------------------------------------------------------------

    def _assign(self, g: dict[str, float]) -> None:
        self._kp, self._ki, self._kd = g["kp"], g["ki"], g["kd"]
        self._gamma, self._sigma, self._k0 = g["gamma"], g["sigma"], g["k0"]
        self._q, self._p = g["pfc_q"], g["pfc_p"]
        self._k_max, self._dead_zone = g["k_max"], g["dead_zone"]

    def gains(self) -> dict[str, float]:
        """Return the current gains as keyword arguments of the constructor."""
        return {
            "kp": self._kp,
            "ki": self._ki,
            "kd": self._kd,
            "gamma": self._gamma,
            "sigma": self._sigma,
            "k0": self._k0,
            "pfc_q": self._q,
            "pfc_p": self._p,
            "k_max": self._k_max,
            "dead_zone": self._dead_zone,
        }

    def set_gains(self, **kw: float) -> None:
        """Change any of the gains while flying, bumpless (see the module docstring).

        Parameters
        ----------
        **kw : float
            Any of ``kp, ki, kd, gamma, sigma, k0, pfc_q, pfc_p, k_max, dead_zone``. All are checked before
            any is applied; on a ValueError nothing changes.
        """
        unknown = sorted(set(kw) - set(SAC_GAIN_NAMES))
        if unknown:
            raise ValueError(
                f"set_gains: unknown gain(s) {', '.join(unknown)}; accepted: {', '.join(SAC_GAIN_NAMES)}"
            )
        merged = self.gains()
        merged.update(kw)
        new = _check_sac_gains(merged)
        f_old = self._kp * self._e + self._ki * self._integral + self._kd * self._edot
        self._assign(new)
        integral = back_calculate_integral(f_old, self._kp, self._ki, self._kd, self._e, self._edot)
        if integral is not None:
            self._integral = integral
        if "pfc_q" in kw or "pfc_p" in kw:
            self._dt = -1.0  # recompute the PFC coefficients at the next step
        if self._k > self._k_max:
            self._k = self._k_max
            self._bound_active = True

    # -- running -------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Return to the initial state: integral 0, PFC 0, ``K = min(k0, k_max)``, snapshot zeroed."""
        self._integral = 0.0
        self._y_pfc = 0.0
        self._k = min(self._k0, self._k_max)
        self._bound_active = self._k0 > self._k_max
        self._k_kept = self._ramp_to = None
        self._ramp_rate = 0.0
        self._e = self._edot = self._used_integral = self._used_y_pfc = self._y_a = self._v = 0.0
        self._used_k = self._k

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

        Parameters
        ----------
        v_prev : float
            The previous law's last command (rad/s^2).
        angle_rad, rate_rad_s, ref_rad, ref_rate_rad_s : float
            The inputs of the next :meth:`update` (to make its output ``v_prev``); the previous law's last
            inputs also do, the first output then differs from ``v_prev`` by this law's response to the change
            of the inputs over one step.
        dt : float, optional
            The control period (s); checked and used to prepare the PFC coefficients. It does not change the
            result (the first output is computed before that step's integration).

        Returns
        -------
        bool
            True if the first output will be ``v_prev`` (to ``START_REL_TOL``). False when ``ki = 0``,
            ``K = min(k0, k_max) = 0``, or the inputs or the back-calculated integral are not finite (or do not
            reproduce ``v_prev``): the axis is then left exactly as :meth:`reset` leaves it.

        Notes
        -----
        ``K`` starts at ``min(k0, k_max)`` and the PFC at 0, as after :meth:`reset`. On success
        :meth:`status` shows the step the first :meth:`update` will repeat (``v == v_prev``), so a
        :meth:`set_gains` before that step keeps its output.

        Raises
        ------
        ValueError
            If ``dt`` is given and is not a finite positive number (nothing changes).
        """
        if dt is not None:
            self._set_dt(dt)
        self.reset()
        k = self._k
        if not k > 0.0:
            return False
        e = angle_rad - ref_rad
        edot = rate_rad_s - ref_rate_rad_s
        y_pfc = self._y_pfc
        integral = back_calculate_integral(-v_prev / k - y_pfc, self._kp, self._ki, self._kd, e, edot)
        if integral is None:
            return False
        y_a = self._kp * e + self._ki * integral + self._kd * edot + y_pfc  # as in update
        v = -k * y_a
        scale = abs(v_prev) + k * (abs(self._kp * e) + abs(self._kd * edot))
        if not (math.isfinite(v) and abs(v - v_prev) <= START_REL_TOL * scale + START_ABS_TOL):
            return False
        self._integral = integral
        self._e = e
        self._edot = edot
        self._used_integral = integral
        self._y_a = y_a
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

        Parameters
        ----------
        dt : float
            Control period (s), > 0.
        angle_rad, rate_rad_s : float
            Measured angle (rad) and its rate (rad/s), paper frame.
        ref_rad, ref_rate_rad_s : float
            Reference angle (rad) and reference rate (rad/s).

        Returns
        -------
        float
            ``v = -K y_a``, the command of the decoupled double integrator (rad/s^2).

        Raises
        ------
        ValueError
            If ``dt`` is not a finite positive number, or the inputs make ``y_a`` non-finite (NaN or inf
            inputs); the state is then left unchanged.
        """
        if dt != self._dt:
            self._set_dt(dt)
        e = angle_rad - ref_rad
        edot = rate_rad_s - ref_rate_rad_s
        integral = self._integral
        y_pfc = self._y_pfc
        y_a = self._kp * e + self._ki * integral + self._kd * edot + y_pfc
        if not math.isfinite(y_a):
            raise ValueError(
                f"SacAxis.update: y_a is {y_a!r} (angle_rad={angle_rad!r}, rate_rad_s={rate_rad_s!r}, "
                f"ref_rad={ref_rad!r}, ref_rate_rad_s={ref_rate_rad_s!r}, integral={integral!r}, "
                f"y_pfc={y_pfc!r}); accepted: finite inputs and states (reset() after a divergence)"
            )
        k = self._k
        v = -k * y_a
        self._integral = integral + dt * e
        self._y_pfc = self._pfc_a * y_pfc + self._pfc_b * v
        if y_a >= self._dead_zone or y_a <= -self._dead_zone:
            k_new = k + dt * (self._gamma * y_a * y_a - self._sigma * k)
        else:
            k_new = k - dt * self._sigma * k
        if self._ramp_to is not None:  # back to the K kept aside while the bound was lower
            r = k + dt * self._ramp_rate
            if r >= self._ramp_to:
                r, self._ramp_to = self._ramp_to, None
            if r > k_new:
                k_new = r
        if k_new > self._k_max:
            self._k = self._k_max
            self._bound_active = True
        elif k_new < 0.0:
            self._k = 0.0
            self._bound_active = True
        else:
            self._k = k_new
            self._bound_active = False
        self._e = e
        self._edot = edot
        self._used_integral = integral
        self._used_y_pfc = y_pfc
        self._y_a = y_a
        self._used_k = k
        self._v = v
        return v

    def set_k_bound(self, k_max: float) -> None:
        """The bound of ``K`` in flight (``autopilot/control/gain_bound.py``). Lower than ``K``: ``K`` is clipped and
        the adapted value kept aside. Higher: ``K`` returns to the lower of the kept value and the bound, ramped
        over :data:`K_RAMP_S`. Nothing else of the state changes."""
        k_max = check_gain("k_max", k_max, allow_inf=True, positive=True)
        if k_max == self._k_max:
            return
        if self._k > k_max:
            self._k_kept = self._k if self._k_kept is None else max(self._k_kept, self._k)
            self._k = k_max
            self._bound_active = True
            self._ramp_to = None
        self._k_max = k_max
        if self._k_kept is not None and k_max > self._k:
            target = min(self._k_kept, k_max)
            if target > self._k:
                self._ramp_to = target
                self._ramp_rate = (target - self._k) / K_RAMP_S
            if k_max >= self._k_kept:
                self._k_kept = None

    @property
    def k_kept(self) -> float | None:
        """The adapted ``K`` kept aside while the bound in flight clips it (None when it does not)."""
        return self._k_kept

    def _set_dt(self, dt: float) -> None:
        self._dt = check_dt(dt)
        self._pfc_a, self._pfc_b = pfc_coefficients(self._dt, self._q, self._p)

    @property
    def k(self) -> float:
        """The current adaptive gain (the one the next step will use)."""
        return self._k

    @property
    def bound_active(self) -> bool:
        """True if the last step (or a ``k_max`` change) clipped ``K``."""
        return self._bound_active

    def record_fields(self) -> tuple:
        """``(y_a, k, bound_active, k_max)`` of the last step, as :meth:`status` has them: what the step's
        record takes (made at every step, so a tuple rather than the status's dictionary)."""
        return self._y_a, self._used_k, self._bound_active, self._k_max

    def status(self) -> dict[str, Any]:
        """Snapshot of the last step, for telemetry.

        Returns
        -------
        dict
            ``e`` (rad), ``edot`` (rad/s), ``integral`` (rad s) and ``y_pfc``, the states that step used,
            ``y_a``, ``k`` (the gain that step used, so ``v == -k * y_a``), ``v`` (rad/s^2),
            ``bound_active`` (bool), ``k_max`` (the bound in force), ``k_next``, the adapted gain the next
            step will use, and ``k_kept``, the adapted gain kept aside while the bound in flight clips it (None
            when it does not). After
            :meth:`reset` all are 0 except ``k = k_next = min(k0, k_max)``.
        """
        return {
            "e": self._e,
            "edot": self._edot,
            "integral": self._used_integral,
            "y_pfc": self._used_y_pfc,
            "y_a": self._y_a,
            "k": self._used_k,
            "v": self._v,
            "bound_active": self._bound_active,
            "k_max": self._k_max,
            "k_next": self._k,
            "k_kept": self._k_kept,
        }


def _check_sac_gains(g: dict[str, Any]) -> dict[str, float]:
    out = {name: check_gain(name, g[name]) for name in SAC_GAIN_NAMES if name != "k_max"}
    out["k_max"] = check_gain("k_max", g["k_max"], allow_inf=True, positive=True)
    return out
