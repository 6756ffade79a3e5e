"""Where a log writer meets the cap on its folder: the unit of sizes, the size a log's open part is sealed
at, the running budgets by folder, and what a writer does to stop.

The writers of the log formats (:class:`protocols.columnlog.ColumnLog`, :class:`protocols.mavlink_link.TlogWriter`)
find the budget of their folder with :func:`budget_for`; the budget itself (``plumbing/logbudget.py``: the
cap, the free-space margin, the thread that removes the oldest segments) registers there when it starts. A
budget offers its writers ``settings`` (``segment_bytes``), ``stopped`` (why logging stopped, or None), and
``opened(path)``, ``sealed()``, ``released(path)`` and ``stop(reason)``.
"""

from __future__ import annotations

from pathlib import Path

MB = 1_000_000
#: The open part of a log is sealed into a segment at this size (the cap's unit of removal).
DEFAULT_SEGMENT_MB = 16.0

_BUDGETS: dict[Path, object] = {}


def register(log_dir: Path, budget) -> None:
    """``budget`` covers the writers under ``log_dir`` from now on."""
    _BUDGETS[Path(log_dir).resolve()] = budget


def unregister(log_dir: Path, budget) -> None:
    """``budget`` no longer covers ``log_dir`` (a later one that replaced it stays)."""
    d = Path(log_dir).resolve()
    if _BUDGETS.get(d) is budget:
        del _BUDGETS[d]


def budget_for(path: str | Path):
    """The running budget whose log directory holds ``path`` (a log file or a log's directory), or None."""
    p = Path(path).resolve()
    for d, b in list(_BUDGETS.items()):
        if d == p.parent or d in p.parents:
            return b
    return None


def stop_writer(f, budget, reason: str | None, open_path) -> None:
    """What a writer does to stop: close its file ``f`` quietly (what it wrote stays readable), say ``reason``
    through its budget (None: the budget stopped it), and let the budget remove ``open_path`` in time."""
    if reason is not None and budget is not None:
        budget.stop(reason)
    try:
        f.close()
    except OSError:
        pass
    if budget is not None:
        budget.released(open_path)
