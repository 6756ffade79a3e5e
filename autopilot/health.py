"""The autopilot's health file, for container health checks: a daemon thread rewrites a small JSON file
every second (atomically: a temporary file, then a rename), and ``python -m autopilot.health PATH`` says
whether it shows a live autopilot.

Healthy means: the file was written within ``--max-age`` seconds (the process is alive), the last sensor
sample is younger than ``--max-age`` (the simulator is talking to us), and the control loop's cycle count
went up since the write about ``--window`` seconds earlier (each cycle answers one sensor sample). The file
keeps the recent (time, cycles) pairs itself, so the checker needs no state of its own.

This module imports only the standard library and ``plumbing.files`` (itself standard library only): the
checker runs every few seconds in the container.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

from plumbing.files import write_atomic

HISTORY = 10  # (time, cycles) pairs kept in the file: 10 s at the default period


def snapshot(loop, core) -> dict:
    """What one write says about the loop and the core's latest record (read from another thread)."""
    last = getattr(loop, "_last_sensor_wall", None)
    age = None if last is None else max(0.0, time.monotonic() - last)
    rec = core.latest
    return {"cycles": int(loop.stats.cycles), "armed": rec.armed, "phase": int(rec.phase), "last_sensor_age_s": age}


class HealthWriter:
    """Rewrites ``path`` every ``period_s`` on a daemon thread until :meth:`close`."""

    def __init__(self, path: str | Path, loop, core, period_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.loop, self.core, self.period_s = loop, core, period_s
        self.history: list[list[float]] = []
        self._stop = threading.Event()
        self.write()  # at once, so a checker never finds the previous process's file fresh
        self._thread = threading.Thread(target=self._run, name="health-file", daemon=True)
        self._thread.start()

    def write(self) -> None:
        now = time.time()
        data = snapshot(self.loop, self.core)
        self.history = (self.history + [[now, data["cycles"]]])[-HISTORY:]
        data.update({"time": now, "pid": os.getpid(), "history": self.history})
        try:
            write_atomic(self.path, json.dumps(data), mode=0o666, durable=False)  # as open() makes a file
        except OSError:
            pass  # a full disk must not stop the autopilot; the checker sees the file go stale

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.write()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def check(data: dict, now: float, max_age_s: float = 3.0, window_s: float = 3.0) -> tuple[bool, str]:
    """(healthy, reason) for the contents of a health file read at wall time ``now``."""
    t = data.get("time")
    if not isinstance(t, int | float):
        return False, "no time in the health file"
    if now - t > max_age_s:
        return False, f"health file is {now - t:.1f} s old (the autopilot is stuck or gone)"
    age = data.get("last_sensor_age_s")
    if age is None:
        return False, "no sensor data received yet"
    if age > max_age_s:
        return False, f"no sensor data for {age:.1f} s"
    hist = [h for h in data.get("history") or [] if isinstance(h, list) and len(h) == 2]
    if len(hist) < 2:
        return False, "too few writes yet to see the loop advance"
    t_now, c_now = hist[-1]
    older = [h for h in hist[:-1] if t_now - h[0] >= window_s]  # the newest write a window ago, or the oldest
    t_then, c_then = older[-1] if older else hist[0]
    if c_now <= c_then:
        return False, f"control loop did not advance in {t_now - t_then:.1f} s (cycles {int(c_now)})"
    return True, (f"ok: {int(c_now - c_then)} cycles in {t_now - t_then:.1f} s, sensor age {age:.3f} s, "
                  f"{'armed' if data.get('armed') else 'disarmed'}, phase {data.get('phase')}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m autopilot.health",
                                 description="Exit 0 if the autopilot's health file shows a live control loop.")
    ap.add_argument("path", help="the file given to `vtav autopilot --health-file`")
    ap.add_argument("--max-age", type=float, default=3.0, metavar="S",
                    help="the file and the last sensor sample must be younger than this (default 3)")
    ap.add_argument("--window", type=float, default=3.0, metavar="S",
                    help="the loop must have advanced over about this many seconds (default 3)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    try:
        data = json.loads(Path(a.path).read_text())
        ok, why = check(data, time.time(), a.max_age, a.window)
    except FileNotFoundError:
        ok, why = False, f"{a.path}: no health file (the autopilot has not started)"
    except (OSError, ValueError) as e:
        ok, why = False, f"{a.path}: unreadable health file: {e}"
    if not a.quiet:
        print(why)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
