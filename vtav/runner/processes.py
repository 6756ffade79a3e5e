"""Stopping the processes a run started: SIGTERM to each (they close their logs), then a bounded wait."""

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
