"""The CPU time of each thread of this process, so that what the helper threads cost the loop is measured.

A helper thread can delay a Python loop in two ways: through the interpreter's lock (it runs Python while the
loop waits to), and through a core (it runs at all while the loop waits for one). A thread's CPU time bounds
both: the time it held the lock is part of it. :func:`snapshot` reads every thread of the process (Linux:
``/proc/self/task/*/schedstat``, nanoseconds, or ``stat`` in clock ticks where schedstat is missing), named
as :mod:`threading` names it, or by the OS name for threads Python did not start (zenoh's runtime: ``rx-0``,
``tx-0``, ...), and :func:`usage` turns two snapshots into each thread's CPU seconds and share of the wall
time between them. Elsewhere both are empty. Reading costs a few microseconds a thread: it is meant for the
start and the end of a loop's run, not for its steps.
"""

from __future__ import annotations

import os
import threading
import time

_TASKS = "/proc/self/task"


def _cpu_s(tid: str) -> float | None:
    try:
        with open(f"{_TASKS}/{tid}/schedstat") as f:
            return int(f.read().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):
        pass
    try:
        with open(f"{_TASKS}/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _os_name(tid: str) -> str:
    try:
        with open(f"{_TASKS}/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return f"thread {tid}"


def snapshot() -> tuple[float, dict[str, float]]:
    """``(wall time, {thread name: CPU seconds so far})``; threads of the same name are added up."""
    wall = time.monotonic()
    try:
        tids = os.listdir(_TASKS)
    except OSError:
        return wall, {}
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for tid in tids:
        cpu = _cpu_s(tid)
        if cpu is None:
            continue
        name = names.get(int(tid)) or _os_name(tid)
        out[name] = out.get(name, 0.0) + cpu
    return wall, out


def usage(before: tuple[float, dict], after: tuple[float, dict], cycles: int | None = None) -> dict:
    """Each thread's CPU between two :func:`snapshot`: ``{name: {"cpu_s", "share", ["us_per_cycle"]}}``, the
    share being of the wall time between them (1.0: a whole core), busiest first; threads that used nothing
    are left out. ``cycles``: the loop's steps in between, for the CPU per step."""
    wall = max(after[0] - before[0], 1e-9)
    rows = []
    for name, cpu in after[1].items():
        used = cpu - before[1].get(name, 0.0)
        if used <= 0:
            continue
        row = {"cpu_s": round(used, 6), "share": round(used / wall, 5)}
        if cycles:
            row["us_per_cycle"] = round(used / cycles * 1e6, 2)
        rows.append((name, row))
    rows.sort(key=lambda r: -r[1]["cpu_s"])
    return dict(rows)
