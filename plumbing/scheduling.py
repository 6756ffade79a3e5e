"""Real-time scheduling of the loops that run against the wall clock.

In real time the simulator must send each sample on its deadline and the autopilot must answer it within the
period: a loop that waits behind other programs' work for a few milliseconds flies the vehicle on old data.
On Linux the loop's thread asks for ``SCHED_FIFO`` (as PX4 does for its tasks on Linux): a thread woken by
its sample then runs at once, ahead of every thread of the normal scheduler. Only the thread that calls
:func:`request_fifo` (the loop) and threads it starts later get the policy; the links' and zenoh's threads,
started before, stay normal. The kernel's real-time throttling (``kernel.sched_rt_runtime_us``, 95 % by
default) keeps the rest of the machine responsive even if a loop were to spin.

Without the permission (no ``CAP_SYS_NICE`` and no ``RLIMIT_RTPRIO``; or, under Docker, a container whose
control group has no real-time time, which is Docker's default) the loop runs on the normal scheduler and
says so once; nothing else changes.
Lockstep needs none of this: the simulator waits for every reply. Paced at ``--speed F`` (:func:`speed_arg`),
a lockstep run is seen by a ground station at F times real time, and a host that holds a process up only
slows it down.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import threading

from plumbing import arguments

#: The SCHED_FIFO priority of the loops when none is given (1..99; the kernel's own threads run at 50).
DEFAULT_PRIORITY = 10
MAX_PRIORITY = 99
#: The interpreter's switch interval in a real-time process (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0005


#: Lockstep: how long a process busy-polls for the other's datagram before it blocks (the reply of a lockstep
#: step usually comes within it, and waking from a blocking call costs more than the round trip); the
#: environment's ``VTAV_LOCKSTEP_SPIN_S`` sets it (0: block at once). A campaign whose runs outnumber the
#: cores sets 0 in its workers: a process spinning there holds a core another run's process is waiting for.
LOCKSTEP_SPIN_S = 0.001
SPIN_ENV = "VTAV_LOCKSTEP_SPIN_S"


#: A campaign's worker may pin each of its runs to one core: with the environment's ``VTAV_RUN_CORE`` = 1,
#: ``pin_runs(index)`` keeps the worker's task thread, and so every process it starts (the warm server and the
#: runs' processes it forks inherit it), on the core of its index; make test's workers do likewise. A lockstep
#: run is two processes that wait for each other: on one core each hand-over is a switch on that core instead
#: of a wake-up across cores. Measured on 2 cores (``bench/sweep_throughput.py``), two pinned workers step no
#: faster than two unpinned ones without the busy-poll, so nothing pins unless asked.
PIN_ENV = "VTAV_RUN_CORE"


def pin_runs(index: int) -> int | None:
    """Pin the calling thread (and what it starts later) to one core of those it may use, chosen by ``index``
    (a worker's number), when ``VTAV_RUN_CORE`` is 1 and the platform can; the core, or None."""
    if os.environ.get(PIN_ENV) != "1" or not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    core = cores[index % len(cores)]
    try:
        os.sched_setaffinity(0, {core})
    except OSError:
        return None
    return core


def lockstep_spin_s() -> float:
    """The lockstep busy-poll (s): ``VTAV_LOCKSTEP_SPIN_S`` when it is a number from 0 to 0.01, else 1 ms."""
    try:
        v = float(os.environ.get(SPIN_ENV, LOCKSTEP_SPIN_S))
    except ValueError:
        return LOCKSTEP_SPIN_S
    return v if 0.0 <= v <= 0.01 else LOCKSTEP_SPIN_S


#: ``--rt-priority``'s value: a whole number 0..99 (0: the normal scheduler); ``plumbing/arguments.py``.
priority_arg = arguments.rt_priority
#: ``--speed F`` of a lockstep run: a finite F from 0 to 1e6 (1: real time; 0: no pace, as fast as it goes).
speed_arg = arguments.speed


def add_argument(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--rt-priority", type=priority_arg, default=DEFAULT_PRIORITY, metavar="P",
                    help=f"real time: run the loop under SCHED_FIFO at priority P (1..{MAX_PRIORITY}) when the "
                         f"system permits it, else on the normal scheduler (default {DEFAULT_PRIORITY}; 0: normal)")


def for_mode(mode: str, priority: int) -> str:
    """What the calling thread (the loop) runs under in ``mode``, for its log and result file: lockstep needs
    nothing (``"lockstep: normal"``); real time prepares the process (:func:`prepare_realtime`) and asks for
    SCHED_FIFO at ``priority`` (:func:`request_fifo`)."""
    if mode == "lockstep":
        return "lockstep: normal"
    prepare_realtime()
    return request_fifo(priority)


def prepare_realtime() -> None:
    """Shorten the interpreter's switch interval to ``SWITCH_INTERVAL_S`` and freeze what start-up made out of
    the garbage collector's way (``gc.freeze``): for the whole process, once, before its loop starts."""
    # Another thread of the process that takes the GIL while the loop sends or waits keeps it until it
    # blocks or for the switch interval (5 ms by default): five samples at 1 kHz. A short one bounds that.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    # Everything made at start-up (modules, tables, compiled kernels) moves out of the collector's reach, so
    # a full collection in flight walks only what the run itself allocates: a shorter pause of the loop.
    gc.freeze()


def request_fifo(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority`` (0: leave it normal). Returns what it runs
    under: ``"SCHED_FIFO 10"``, or ``"normal"`` with the reason."""
    if priority <= 0:
        return "normal (--rt-priority 0)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal (SCHED_FIFO: not on this system)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return ("normal (SCHED_FIFO not permitted: it needs CAP_SYS_NICE or an RLIMIT_RTPRIO, and real-time time "
                "in the process's control group)")
    except OSError as e:
        return f"normal (SCHED_FIFO {priority}: {e.strerror or e})"
    return f"SCHED_FIFO {priority}"


def permitted() -> bool:
    """Whether this process may put a thread under SCHED_FIFO; tried on a thread of its own and undone."""
    out: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (AttributeError, OSError):
            out.append(False)
            return
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        out.append(True)

    t = threading.Thread(target=probe, name="sched-probe")
    t.start()
    t.join(10)
    return out == [True]
