"""The faults' timeline: the scenario's ``[[simulator.events]]`` and the faults a ground station injects, started
and ended at step boundaries, with the record of each (``simulator/faults/catalogue.py`` is the catalogue).

A scenario event is a table with ``at_s`` (seconds from release), an optional ``until_s`` (absent: to the end of
the run), ``fault`` and the fault's arguments, checked with the file's other keys. A ground station's request
(``simulator/faults/service.py``) is checked in full on arrival, queued, and applied by the simulator's loop at its
next step boundary (:meth:`Timeline.boundary`), which is when it is acknowledged: in lockstep an injected fault
takes effect at a step the log names. Everything here runs on the loop's thread except :meth:`Timeline.submit`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from plumbing.bounded_log import BoundedLog
from plumbing.schema import ConfigError
from simulator.faults.catalogue import BY_NAME, FaultError, check_args, lookup

EVENT_KEYS = ("at_s", "until_s", "fault", "id")
#: An event's ``id``: a name a sweep axis can give it by (``simulator.events.fan1.scale``)
ID_ACCEPTED = "a name of letters, digits, _ and -, starting with a letter, unique among the events"
MAX_TIME_S = 1e6
#: Finished events kept for the summary (the newest; the older ones are counted)
DONE_KEPT = 1000
APPLY_TIMEOUT_S = 2.0  # a request the loop has not applied by then is withdrawn and refused


@dataclass
class Event:
    """One fault over a window of run time; ``start_*``/``end_*`` are filled in when it starts and ends."""

    fault: str
    args: dict
    at_s: float
    until_s: float | None = None
    source: str = "scenario"  # or "gcs"
    start_s: float | None = None
    start_step: int | None = None
    end_s: float | None = None
    end_step: int | None = None
    ended_by: str | None = None  # "until", "clear", "end of run"
    id: str | None = None  # the scenario's name of it, if it gave one

    def record(self) -> dict:
        return {"fault": self.fault, "args": dict(self.args), "source": self.source, "at_s": self.at_s,
                "until_s": self.until_s, "start_s": self.start_s, "start_step": self.start_step,
                "end_s": self.end_s, "end_step": self.end_step, "ended_by": self.ended_by}

    def text(self) -> str:
        args = " ".join(f"{k}={v:g}" for k, v in self.args.items())
        return f"{self.fault}{' ' + args if args else ''} ({self.source})"


def parse_events(data: object, source: str, prefix: str = "simulator.events") -> tuple[Event, ...]:
    """The ``[[simulator.events]]`` array of tables; ConfigError naming the file, the key, the value and what is
    accepted."""
    if data is None:
        return ()
    if not isinstance(data, list):
        raise ConfigError(source, prefix, data, "an array of tables ([[simulator.events]])")
    out = []
    ids: set[str] = set()
    for i, t in enumerate(data):
        key = f"{prefix}[{i}]"
        if not isinstance(t, dict):
            raise ConfigError(source, key, t, "a table with at_s, fault and the fault's arguments")
        if "id" in t:
            if not valid_id(t["id"]) or t["id"] in ids:
                raise ConfigError(source, f"{key}.id", t["id"], ID_ACCEPTED)
            ids.add(t["id"])
        try:
            fault = lookup(t.get("fault", "<missing>"), f"{key}.fault")
            at_s = _time(t.get("at_s", "<missing>"), f"{key}.at_s")
            until_s = None if "until_s" not in t else _time(t["until_s"], f"{key}.until_s")
            if until_s is not None and until_s <= at_s:
                raise FaultError(f"{key}.until_s", until_s, f"a time after at_s = {at_s:g}")
            args = check_args(fault, {k: v for k, v in t.items() if k not in EVENT_KEYS}, key)
        except FaultError as e:
            raise ConfigError(source, e.key, e.value, e.accepted) from None
        out.append(Event(fault.name, args, at_s, until_s, id=t.get("id")))
    return tuple(out)


def valid_id(v: object) -> bool:
    """Whether ``v`` can be an event's ``id``: a name a dotted sweep key can hold (no dots, no brackets)."""
    return isinstance(v, str) and v[:1].isascii() and v[:1].isalpha() and all(
        c.isascii() and (c.isalnum() or c in "_-") for c in v)


def _time(v: object, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= MAX_TIME_S:
        raise FaultError(key, v, f"seconds from release in [0 .. {MAX_TIME_S:g}]")
    return float(v)


def check_mode(events: tuple[Event, ...], lockstep: bool, source: str) -> None:
    """Refuse, before a run starts, the events its mode cannot do (``pause`` in lockstep)."""
    for i, e in enumerate(events):
        if lockstep and BY_NAME[e.fault].realtime_only:
            raise ConfigError(source, f"simulator.events[{i}].fault", e.fault,
                              f"a fault other than {e.fault} in lockstep: {e.fault} is real time only (a lockstep "
                              "simulator waits for every reply, so a stalled host only slows the run)")


@dataclass
class Request:
    """A ground station's inject or clear, waiting for the loop's next step boundary."""

    op: str  # "inject" or "clear"
    fault: str | None
    args: dict = field(default_factory=dict)
    duration_s: float | None = None
    done: threading.Event = field(default_factory=threading.Event)
    result: dict | None = None
    error: str | None = None
    withdrawn: bool = False


class Timeline:
    """The scheduled events, the active ones and the finished ones; stepped by the loop at each boundary."""

    def __init__(self, events: tuple[Event, ...] = (), *, lockstep: bool = True) -> None:
        self.lockstep = lockstep
        self.scheduled = sorted((Event(**{**e.__dict__, "args": dict(e.args)}) for e in events),
                                key=lambda e: e.at_s)
        self.active: list[Event] = []
        self.done = BoundedLog(DONE_KEPT)  # the newest finished events; the older ones counted
        self.changed = True  # the effects must be computed again
        self.on_change = None  # called with ("start"|"end", Event) on the loop's thread
        self._lock = threading.Lock()
        self._requests: list[Request] = []

    # --- from the ground station (any thread) -------------------------------------------------------------
    def check_request(self, op: str, name: object, args: dict, duration_s: object) -> Request:
        """A request checked in full (FaultError saying what is accepted), not yet queued."""
        if op == "clear":
            if name is not None:
                lookup(name)
            return Request("clear", name)
        fault = lookup(name)
        if fault.realtime_only and self.lockstep:
            raise FaultError("fault", fault.name, f"a fault other than {fault.name}: {fault.name} is real time "
                             "only, and this simulator runs in lockstep")
        checked = check_args(fault, args, "fault")
        if duration_s is not None:
            if isinstance(duration_s, bool) or not isinstance(duration_s, int | float) \
                    or not 0.0 < duration_s <= MAX_TIME_S:
                raise FaultError("duration_s", duration_s, f"seconds in (0 .. {MAX_TIME_S:g}], or none (until "
                                 "cleared)")
            duration_s = float(duration_s)
        return Request("inject", fault.name, checked, duration_s)

    def submit(self, req: Request, timeout_s: float = APPLY_TIMEOUT_S) -> Request:
        """Queue a checked request and wait for the loop to apply it; withdrawn and refused when it does not
        come to a step boundary in time (a lockstep simulator whose autopilot stopped answering)."""
        with self._lock:
            self._requests.append(req)
        if not req.done.wait(timeout_s):
            with self._lock:
                if not req.done.is_set():
                    req.withdrawn = True
                    req.error = (f"not applied: the simulator came to no step boundary within {timeout_s:g} s "
                                 "(it is not stepping)")
                    req.done.set()
        return req

    # --- on the loop's thread -----------------------------------------------------------------------------
    def boundary(self, t_s: float | None, step: int) -> None:
        """At a step boundary (``t_s`` the run's clock, None while waiting): the ground station's requests
        first, then the scenario's events whose time has come, then the ends."""
        if self._requests:
            with self._lock:
                reqs, self._requests = self._requests, []
                for r in reqs:
                    if not r.withdrawn:
                        self._apply(r, t_s, step)
                        r.done.set()
        if t_s is None:
            return
        while self.scheduled and self.scheduled[0].at_s <= t_s:
            self._start(self.scheduled.pop(0), t_s, step)
        if self.active:  # (at every step: no list made while nothing is active)
            for e in [e for e in self.active if e.until_s is not None and e.until_s <= t_s]:
                self._end(e, t_s, step, "until")

    def _apply(self, r: Request, t_s: float | None, step: int) -> None:
        now = 0.0 if t_s is None else t_s
        if r.op == "clear":
            gone = [e for e in self.active if r.fault is None or e.fault == r.fault]
            for e in gone:
                self._end(e, now, step, "clear")
            r.result = {"cleared": [e.fault for e in gone], "step": step, "t_s": now}
            return
        until = None if r.duration_s is None else now + r.duration_s
        e = Event(r.fault, r.args, now, until, source="gcs")
        self._start(e, now, step)
        r.result = {"fault": e.fault, "args": e.args, "step": step, "t_s": now, "until_s": until}

    def _start(self, e: Event, t_s: float, step: int) -> None:
        e.start_s, e.start_step = t_s, step
        self.active.append(e)
        self.changed = True
        if self.on_change:
            self.on_change("start", e)

    def _end(self, e: Event, t_s: float, step: int, why: str) -> None:
        e.end_s, e.end_step, e.ended_by = t_s, step, why
        self.active.remove(e)
        self.done.append(e)
        self.changed = True
        if self.on_change:
            self.on_change("end", e)

    def finish(self, t_s: float, step: int) -> None:
        """The run is over: what is still active ends with it."""
        for e in list(self.active):
            self._end(e, t_s, step, "end of run")

    def records(self) -> list[dict]:
        """Every event that started, in the order of its start (the simulator's summary)."""
        return [e.record() for e in sorted([*self.done, *self.active], key=lambda e: (e.start_step, e.start_s))]
