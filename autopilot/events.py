"""The autopilot's events as they happen, for observers (``vtav/<id>/events``, docs/protocol.md, "Events").

Where the autopilot already says something or changes state (its output lines, a parameter changed, arming,
the flight mode, a failsafe monitor, the bound of K, the simulator's phase, the battery level), it calls
:meth:`Events.emit` with the event's kind and fields (``protocols.zenoh_keys.EVENT_KINDS``). ``emit`` only calls
the sinks subscribed (none: it returns at once); a sink must be cheap and must not block, because it runs on the
thread that emits, the control loop's among them: the zenoh node's sink numbers the event and hands it to its
publisher thread through a bounded queue (drops counted), which encodes and publishes it.
"""

from __future__ import annotations

from collections.abc import Callable

Sink = Callable[[str, dict], None]

#: Words that make an output line a warning rather than info (a text event's severity)
WARNING_WORDS = ("warning", "refused", "failed", "not started", "not published", "stopped", "lost", "silent")


def severity_of(text: str) -> str:
    """The severity of one of the autopilot's output lines: ``warning`` for its warnings and refusals (a failsafe
    entered: ``critical``), ``info`` otherwise (``protocols.zenoh_keys.SEVERITIES``)."""
    low = text.lower()
    if "failsafe" in low and "entered" in low:
        return "critical"
    if any(w in low for w in WARNING_WORDS):
        return "warning"
    return "info"


class Events:
    """The sinks of the autopilot's events; :meth:`emit` from any thread."""

    __slots__ = ("_sinks", "errors")

    def __init__(self) -> None:
        self._sinks: tuple[Sink, ...] = ()
        self.errors = 0  # exceptions raised by sinks (swallowed: an observer never stops the loop)

    def subscribe(self, sink: Sink) -> Callable[[], None]:
        """Call ``sink(kind, fields)`` for every event from now on; returns the unsubscribe function."""
        self._sinks = (*self._sinks, sink)

        def unsubscribe() -> None:
            self._sinks = tuple(s for s in self._sinks if s is not sink)

        return unsubscribe

    @property
    def observed(self) -> bool:
        """Whether anyone listens (an event's fields need not be made otherwise)."""
        return bool(self._sinks)

    def emit(self, kind: str, /, **fields) -> None:
        """One event of ``kind`` with its fields, to every sink."""
        for sink in self._sinks:
            try:
                sink(kind, fields)
            except Exception:
                self.errors += 1

    def teller(self, say: Callable[[str], None]) -> Callable[[str], None]:
        """``say``, and each line as a ``text`` event too."""

        def tell(text: str) -> None:
            say(text)
            if self._sinks:
                text = str(text)
                self.emit("text", severity=severity_of(text), text=text)

        return tell
