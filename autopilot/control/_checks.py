"""Argument checks shared by the control laws (ValueError messages that say what is accepted)."""

from __future__ import annotations

import math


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
