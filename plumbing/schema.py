"""Validation of scenario sections handed to a process: every error names the file, the key, the value and
what is accepted."""

from __future__ import annotations

import difflib
import math
from typing import Any


class ConfigError(ValueError):
    """A bad scenario entry: ``source`` (file), dotted ``key``, the bad ``value`` and what is ``accepted``."""

    def __init__(self, source: str, key: str, value: Any, accepted: str) -> None:
        self.source, self.key, self.value, self.accepted = source, key, value, accepted
        super().__init__(f"{source}: {key} = {value!r} is not valid; accepted: {accepted}")


class Section:
    """Reads typed keys out of one table of a scenario file, remembering which keys were used."""

    def __init__(self, data: Any, source: str, prefix: str) -> None:
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(source, prefix, data, "a table")
        self.data, self.source, self.prefix = data, source, prefix
        self.used: set[str] = set()

    def _key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def sub(self, k: str) -> Section:
        self.used.add(k)
        return Section(self.data.get(k), self.source, self._key(k))

    def has(self, k: str) -> bool:
        return k in self.data

    def number(self, k: str, default: float, lo: float = -math.inf, hi: float = math.inf,
               integer: bool = False, lo_open: bool = False) -> float:
        self.used.add(k)
        v = self.data.get(k, default)
        kind = "an integer" if integer else "a number"
        rng = f"{'(' if lo_open else '['}{lo:g} .. {hi:g}]"
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if ok and integer and not float(v).is_integer():
            ok = False
        if ok and (not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo)):
            ok = False
        if not ok:
            raise ConfigError(self.source, self._key(k), v, f"{kind} in {rng}")
        return int(v) if integer else float(v)

    def boolean(self, k: str, default: bool) -> bool:
        self.used.add(k)
        v = self.data.get(k, default)
        if not isinstance(v, bool):
            raise ConfigError(self.source, self._key(k), v, "true or false")
        return v

    def choice(self, k: str, default: str, choices: tuple[str, ...]) -> str:
        self.used.add(k)
        v = self.data.get(k, default)
        if v not in choices:
            raise ConfigError(self.source, self._key(k), v, "one of " + ", ".join(repr(c) for c in choices))
        return v

    def vector(self, k: str, default, n: int, lo: float = -math.inf, hi: float = math.inf) -> tuple:
        self.used.add(k)
        v = self.data.get(k, default)
        ok = isinstance(v, (list, tuple)) and len(v) == n and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and lo <= c <= hi
            for c in v
        )
        if not ok:
            raise ConfigError(self.source, self._key(k), v, f"a list of {n} numbers in [{lo:g} .. {hi:g}]")
        return tuple(float(c) for c in v)

    def finish(self) -> None:
        """Refuse keys nobody read (a typo must not pass silently)."""
        for k in self.data:
            if k not in self.used:
                close = difflib.get_close_matches(k, sorted(self.used), n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise ConfigError(self.source, self._key(k), self.data[k],
                                  f"{hint}known keys: {', '.join(sorted(self.used))}")


def read_section(path, table: str) -> tuple[dict | None, str]:
    """The ``[table]`` of a scenario file and the file's name, or a ConfigError saying the TOML is broken."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), "<file>", "", f"valid TOML ({e})") from None
    return data.get(table), str(path)
