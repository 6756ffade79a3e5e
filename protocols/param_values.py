"""The one check of a parameter value against its declaration (name, type, range), shared by the autopilot's
parameter store and the ground station's check before it sends a set; and the short text of a number used
in their messages and in the generated parameter page.

The autopilot raises its ``ParamError`` with these messages, the GCS its ``PayloadError``: both wrap
:class:`ParamValueError`, so the two sides refuse the same values with the same words.
"""

from __future__ import annotations

import math
import numbers

#: The parameter types: ``int`` parameters take whole numbers only.
TYPES: tuple[str, ...] = ("float", "int")


class ParamValueError(ValueError):
    """A value a parameter does not accept; the message names the parameter, the value and what is accepted."""


def format_number(x: float | int, digits: int = 6) -> str:
    """Short text for a number in messages and docs (``1e5``, ``0.001``, ``5.4249``), to ``digits`` digits."""
    if isinstance(x, bool):
        return repr(x)
    if isinstance(x, int):
        return str(x)
    if math.isinf(x) or math.isnan(x):
        return repr(x)
    if x != 0.0 and (abs(x) >= 1e5 or abs(x) < 1e-4):
        mant, exp = f"{x:.{digits - 1}e}".split("e")
        mant = mant.rstrip("0").rstrip(".")
        return f"{mant}e{int(exp)}"
    return f"{x:.{digits}g}"


def accepted_text(typ: str, lo: float | int, hi: float | int) -> str:
    """The accepted range of a parameter as the messages say it: ``0 .. 1e5 (float)``."""
    return f"{format_number(lo)} .. {format_number(hi)} ({typ})"


def check_param(name: str, typ: str, lo: float | int, hi: float | int, value: object) -> float | int:
    """``value`` converted to the parameter's type, or :class:`ParamValueError` saying why.

    ``int`` parameters accept only integral numbers (``1`` or ``1.0``); ``float`` parameters accept any
    finite real number. Booleans and strings are refused; so are values outside ``[lo, hi]``.
    """
    def refused(why: str) -> ParamValueError:
        shown = format_number(value) if isinstance(value, int | float) and not isinstance(value, bool) else repr(value)
        return ParamValueError(f"{name}: {shown} {why}; accepted: {accepted_text(typ, lo, hi)}")

    if isinstance(value, bool) or type(value).__name__ == "bool_" or not isinstance(value, numbers.Real):
        raise refused("is not a number")
    x = float(value)
    if not math.isfinite(x):
        raise refused("is not finite")
    if typ == "int":
        if x != math.floor(x):
            raise refused("is not a whole number")
        out: float | int = int(x)
    else:
        out = x
    if not (lo <= out <= hi):
        raise refused("is out of range")
    return out
