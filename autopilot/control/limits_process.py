"""The stability limits of ``K`` (``stability.py``) for a real-time binding, computed in a child process.

A binding whose limits were not seen before searches them: 50 to 100 ms of Python (eigenvalue problems on
a grid, then bisection). Computed on a thread of the autopilot (the zenoh request thread preparing a gain
set, the binder's thread), that Python holds the interpreter's lock in slices the control loop has to wait
for: the real-time loop's reply reached 2 ms at p99.9 with a gain set every second. :class:`ProcessLimits`
asks a child process (``python -m autopilot.control.limits_process``, :func:`_serve`) instead: the asking
thread waits in a read, without the lock, and the loop runs. The child is started on the first request, on
the normal scheduler, and computes exactly what the in-process functions compute (the same code, the
floats round-trip exactly through JSON), so a binding is the same whichever way its limits were found.
A child that ends or cannot start is started again at the next request; one that cannot answer a request
leaves it to the asking thread (said once), so a gain set is never refused for the child's sake.

Lockstep binds in the loop's own thread at a step boundary, where the loop waits for the binding anyway:
it uses :data:`IN_PROCESS`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

from autopilot.control.stability import sac_delay_limits, sac_gain_limit

#: What a child's refusal may be raised as in the parent (what ``stability.py`` raises for inputs it refuses).
_ERRORS = {"ValueError": ValueError, "ZeroDivisionError": ZeroDivisionError, "OverflowError": OverflowError,
           "ArithmeticError": ArithmeticError, "FloatingPointError": FloatingPointError}


class InProcessLimits:
    """The limits computed by the calling thread (``stability.py``'s cached functions)."""

    def gain_limit(self, rate_hz: float, delay: int, loop_gain: float, *gains: float) -> float:
        return sac_gain_limit(rate_hz, delay, loop_gain, *gains)

    def delay_limits(self, rate_hz: float, delays: tuple[int, ...], loop_gain: float,
                     *gains: float) -> tuple[float, ...]:
        return sac_delay_limits(rate_hz, delays, loop_gain, *gains)


IN_PROCESS = InProcessLimits()


class ProcessLimits(InProcessLimits):
    """The limits computed by a child process, cached here; thread-safe (one request at a time)."""

    def __init__(self, say=print) -> None:
        self.say = say
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._cache: dict[tuple, object] = {}
        self.asked = 0  # requests the child answered
        self.fell_back = 0  # requests computed here because the child could not answer

    def gain_limit(self, rate_hz: float, delay: int, loop_gain: float, *gains: float) -> float:
        return self._ask("gain_limit", (float(rate_hz), int(delay), float(loop_gain), *map(float, gains)))

    def delay_limits(self, rate_hz: float, delays: tuple[int, ...], loop_gain: float,
                     *gains: float) -> tuple[float, ...]:
        args = (float(rate_hz), tuple(int(d) for d in delays), float(loop_gain), *map(float, gains))
        return tuple(self._ask("delay_limits", args))

    def _ask(self, what: str, args: tuple):
        key = (what, args)
        with self._lock:
            if key in self._cache:
                return self._cache[key]
            try:
                answer = self._request(what, args)
            except (OSError, EOFError, ValueError) as e:  # the child died, could not start or answered garbage
                self._stop()
                self.fell_back += 1
                if self.fell_back == 1:
                    self.say(f"the stability limits' process could not answer ({type(e).__name__}: {e}); "
                             f"this thread computes them")
                answer = {"value": getattr(IN_PROCESS, what)(*args)}  # may raise as it would have
            else:
                self.asked += 1
            if "error" in answer:  # the computation refused its inputs: the same error as in process
                raise _ERRORS.get(answer["type"], ValueError)(answer["error"])
            value = answer["value"]
            value = tuple(value) if isinstance(value, list) else value
            self._cache[key] = value
            return value

    def _request(self, what: str, args: tuple) -> dict:
        if self._proc is None or self._proc.poll() is not None:
            self._proc = subprocess.Popen([sys.executable, "-m", "autopilot.control.limits_process"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                          close_fds=True)
        self._proc.stdin.write(json.dumps({"what": what, "args": args}) + "\n")
        self._proc.stdin.flush()
        line = self._proc.stdout.readline()  # waits without the interpreter's lock
        if not line:
            raise EOFError(f"it ended (code {self._proc.poll()})")
        answer = json.loads(line)
        if not isinstance(answer, dict) or not ("value" in answer or "error" in answer):
            raise ValueError(f"an answer that is not one: {line[:80]!r}")
        return answer

    def _stop(self) -> None:
        p, self._proc = self._proc, None
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=5)

    def close(self) -> None:
        with self._lock:
            p, self._proc = self._proc, None
        if p is not None and p.poll() is None:
            p.stdin.close()  # the child ends at the end of its input
            try:
                p.wait(timeout=2)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


def _serve() -> None:
    """The child: for each line ``{"what", "args"}`` one line ``{"value"}`` or ``{"error", "type"}``. It runs
    on the normal scheduler whatever the asking thread ran under, and ends at the end of its input (when the
    autopilot closes it or has gone)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    for line in sys.stdin:
        try:
            job = json.loads(line)
            what, args = job["what"], job["args"]
            if what == "delay_limits":
                args = (args[0], tuple(args[1]), *args[2:])
            elif what != "gain_limit":
                raise ValueError(f"{what!r} is not a request; accepted: gain_limit, delay_limits")
            answer = {"value": getattr(IN_PROCESS, what)(*args)}
        except Exception as e:  # the parent raises it as the in-process call would have
            answer = {"error": str(e), "type": type(e).__name__}
        try:
            sys.stdout.write(json.dumps(answer) + "\n")
            sys.stdout.flush()
        except BrokenPipeError:  # the autopilot has gone: so does the child
            return


if __name__ == "__main__":
    _serve()
