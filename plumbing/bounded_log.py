"""A record that keeps the newest entries only: the lists a long flight would otherwise grow without bound
(the command log, the failsafe transitions, the finished faults), with what was dropped counted."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator


class BoundedLog:
    """The newest ``maxlen`` entries, in order; :attr:`total` counts every entry, :attr:`dropped` the ones
    gone to make room."""

    __slots__ = ("_d", "total")

    def __init__(self, maxlen: int) -> None:
        self._d: deque = deque(maxlen=maxlen)
        self.total = 0

    def append(self, entry) -> None:
        self._d.append(entry)
        self.total += 1

    @property
    def dropped(self) -> int:
        return self.total - len(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __iter__(self) -> Iterator:
        return iter(self._d)

    def __getitem__(self, i: int):
        return self._d[i]

    def __repr__(self) -> str:
        return f"BoundedLog({list(self._d)!r}, total={self.total})"
