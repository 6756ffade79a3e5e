"""The validated, thread-safe parameter store with change observers (files: :mod:`autopilot.params.saved`)."""

from __future__ import annotations

import difflib
import threading
from collections.abc import Callable, Iterator, Mapping
from typing import Any, NamedTuple

from autopilot.params.table import BY_NAME, PARAMS, ParamDef
from protocols import param_values
from protocols.param_values import ParamValueError, check_param, format_number

__all__ = ["Observer", "ParamEntry", "ParamError", "ParamStore", "accepted_text", "check_value", "format_number"]

Observer = Callable[[str, Any, Any], None]


class ParamError(ValueError):
    """A refused parameter operation; the message names the parameter, the bad value and what is accepted."""


class ParamEntry(NamedTuple):
    """A declared parameter and its current value."""

    definition: ParamDef
    value: float | int


def accepted_text(p: ParamDef) -> str:
    """The accepted range of a parameter, as used in error messages."""
    return param_values.accepted_text(p.type, p.min, p.max)


def check_value(p: ParamDef, value: object) -> float | int:
    """Return ``value`` converted to the parameter's type, or raise :class:`ParamError`.

    ``int`` parameters accept only integral numbers (``1`` or ``1.0``); ``float`` parameters accept any
    finite real number. Booleans and strings are refused; so are values outside ``[min, max]``. The check
    is :func:`protocols.param_values.check_param`, the one the ground station makes before it sends.
    """
    try:
        return check_param(p.name, p.type, p.min, p.max, value)
    except ParamValueError as e:
        raise ParamError(str(e)) from None


class ParamStore:
    """Parameter values, validated against the declared table; safe to use from several threads.

    Parameters
    ----------
    table : tuple of ParamDef
        The declared parameters (default: :data:`autopilot.params.table.PARAMS`); its order is the index
        order of the MAVLink parameter protocol.
    Notes
    -----
    Observers (:meth:`subscribe`) are called after a value has changed, outside the
    store's lock, in the thread that made the change, with ``(name, old, new)``.
    """

    def __init__(self, table: tuple[ParamDef, ...] = PARAMS) -> None:
        self._table = tuple(table)
        self._defs = BY_NAME if table is PARAMS else {p.name: p for p in self._table}
        if len(self._defs) != len(self._table):
            raise ValueError("table: duplicate parameter names; accepted: unique names")
        self._index = {p.name: i for i, p in enumerate(self._table)}
        self._values: dict[str, float | int] = {p.name: p.default for p in self._table}
        self._lock = threading.RLock()
        self._observers: list[Observer] = []

    # -- reading ------------------------------------------------------------------------------------

    def definition(self, name: str) -> ParamDef:
        """The declaration of ``name``; :class:`ParamError` with close matches when unknown."""
        p = self._defs.get(name)
        if p is None:
            raise ParamError(self._unknown(name))
        return p

    def get(self, name: str) -> float | int:
        """The current value of ``name``."""
        with self._lock:
            if name not in self._values:
                raise ParamError(self._unknown(name))
            return self._values[name]

    def __getitem__(self, name: str) -> float | int:
        return self.get(name)

    def __contains__(self, name: object) -> bool:
        return name in self._defs

    def __len__(self) -> int:
        return len(self._table)

    def __iter__(self) -> Iterator[str]:
        return iter(p.name for p in self._table)

    def list(self) -> list[ParamEntry]:
        """All definitions with their current values, in table order."""
        with self._lock:
            return [ParamEntry(p, self._values[p.name]) for p in self._table]

    def as_dict(self) -> dict[str, float | int]:
        """A copy of all values, name -> value, in table order."""
        with self._lock:
            return {p.name: self._values[p.name] for p in self._table}

    def index_of(self, name: str) -> int:
        """The stable index of ``name`` (table order), for the MAVLink parameter protocol."""
        if name not in self._index:
            raise ParamError(self._unknown(name))
        return self._index[name]

    def by_index(self, index: int) -> ParamEntry:
        """The parameter at ``index`` (table order) with its current value."""
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(self._table):
            raise ParamError(
                f"parameter index {index!r} is out of range; accepted: 0 .. {len(self._table) - 1} (int)"
            )
        p = self._table[index]
        with self._lock:
            return ParamEntry(p, self._values[p.name])

    # -- writing ------------------------------------------------------------------------------------

    def set(self, name: str, value: object) -> float | int:
        """Validate and store ``value``; return the stored value (converted to the parameter's type).

        Raises
        ------
        ParamError
            Unknown name, wrong type, not finite or out of range; the stored value is then unchanged.
        """
        return self._apply({name: value}, source=None, notify=True)[name]

    def apply_overrides(
        self, overrides: Mapping[str, object], source: str = "overrides"
    ) -> dict[str, float | int]:
        """Validate every entry of ``overrides``, then apply them all (all or nothing).

        Parameters
        ----------
        overrides : mapping
            Name -> value.
        source : str
            Where the overrides came from, named in error messages (a file, a scenario, ...).

        Returns
        -------
        dict
            The stored values of the overridden parameters.
        """
        if not isinstance(overrides, Mapping):
            raise ParamError(
                f"{source}: {type(overrides).__name__} is not accepted; accepted: a name -> value mapping"
            )
        return self._apply(overrides, source=source, notify=True)

    def subscribe(self, callback: Observer) -> Callable[[], None]:
        """Call ``callback(name, old, new)`` after each change of a value; returns an unsubscribe function.

        An exception raised by a callback propagates to the caller of ``set`` (the value stays set) and the
        later callbacks for that change are not called.
        """
        with self._lock:
            self._observers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._observers:
                    self._observers.remove(callback)

        return unsubscribe

    # -- internals ----------------------------------------------------------------------------------

    def _unknown(self, name: object) -> str:
        close = difflib.get_close_matches(str(name).upper(), list(self._defs), n=3, cutoff=0.6)
        hint = (
            f"close matches: {', '.join(close)}" if close else "see docs/parameters.md for the declared names"
        )
        return f"unknown parameter {name!r}; {hint}"

    def _apply(
        self, updates: Mapping[str, object], *, source: str | None, notify: bool
    ) -> dict[str, float | int]:
        checked: dict[str, float | int] = {}
        for name, value in updates.items():
            try:
                if not isinstance(name, str) or name not in self._defs:
                    raise ParamError(self._unknown(name))
                checked[name] = check_value(self._defs[name], value)
            except ParamError as exc:
                raise ParamError(f"{source}: key {name!r}: {exc}" if source else str(exc)) from None
        with self._lock:
            old = {name: self._values[name] for name in checked}
            self._values.update(checked)
            observers = list(self._observers) if notify else []
        for name, new in checked.items():
            if old[name] != new:
                for callback in observers:
                    callback(name, old[name], new)
        return checked
