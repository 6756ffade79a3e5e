"""Stopping the processes a run started: SIGTERM to each (they close their logs), then a bounded wait; and
saying how one of them ended."""

from __future__ import annotations

import signal
import subprocess


def stop_all(procs, timeout_s: float = 10.0) -> None:
    """Ask every process still running to stop, wait up to ``timeout_s`` for each, kill what is left."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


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
