"""Starting and stopping the processes a run needs: each in its own process group that dies with the process
that started it (Linux), SIGTERM to each at the end (they close their logs), then a bounded wait, then SIGKILL
to whatever is left of the group; and saying how one of them ended."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys

_PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def die_with_parent() -> None:
    """In the child, before exec: SIGKILL when the thread that started it ends (a runner killed, a Dask worker
    that died): a run never outlives what was running it."""
    if _libc is not None:
        _libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


#: what may start a process instead of ``Popen`` (``vtav.runner.warm.start`` once warm starts are on): called
#: with the command and the ``Popen`` keywords, it returns a ``Popen``-like process, or None to start it cold
_starter = None


def set_starter(starter) -> None:
    global _starter
    _starter = starter


def start_in_group(cmd: list[str], **popen_kw) -> subprocess.Popen:
    """``Popen`` in a new session (its own process group, so :func:`stop_all` reaches anything it starts)
    that is killed when its parent dies; started warm (forked by ``vtav.runner.warm``'s server, the same
    contract) when warm starts are on and the server can take it."""
    if _starter is not None:
        p = _starter(cmd, popen_kw)
        if p is not None:
            return p
    p = subprocess.Popen(cmd, start_new_session=True, preexec_fn=die_with_parent, **popen_kw)
    p.own_group = True
    return p


def _signal(p: subprocess.Popen, sig: int) -> None:
    try:
        if getattr(p, "own_group", False):
            os.killpg(p.pid, sig)
        elif p.poll() is None:
            p.send_signal(sig)
    except ProcessLookupError:  # already gone, and its group with it
        pass


def stop_all(procs, timeout_s: float = 10.0) -> None:
    """Ask every process still running to stop, wait up to ``timeout_s`` for each, kill what is left (for one
    started by :func:`start_in_group`, everything left in its group)."""
    for p in procs:
        if p.poll() is None:
            _signal(p, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _signal(p, signal.SIGKILL)
            p.wait()
        if getattr(p, "own_group", False):
            _signal(p, signal.SIGKILL)  # anything it started that is still in its group


def describe_exit(returncode: int) -> str:
    """How a process ended, from its ``Popen.returncode``: "exited with code 2", "was killed by SIGKILL"."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"was killed by {name}"
    return f"exited with code {returncode}"


def exit_status(returncode: int) -> int:
    """The shell's exit status for a process that ended so: its code, or 128 + the signal that killed it."""
    return 128 - returncode if returncode < 0 else returncode
