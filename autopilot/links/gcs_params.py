"""The parameter microservice of the MAVLink ground-station link: PARAM_REQUEST_LIST (the whole table, a
few PARAM_VALUEs per tick), PARAM_REQUEST_READ, PARAM_SET through the core's one command path, and the
echo of every change, whoever made it (zenoh, the CLI, this link).

Values travel C-cast in the float field (autopilot/links/gcs_streams.py). A set is answered by the echo
of the new value, or of the unchanged one with the reason as STATUSTEXT when it is refused.
"""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.links import gcs_streams as gs

if TYPE_CHECKING:
    from autopilot.links.gcs_link import GcsLink

M = mavlink

PARAMS_PER_TICK = 8  # PARAM_VALUEs of a full list sent in one tick


class ParamProtocol:
    """The parameter protocol of one link; call :meth:`close` to stop listening to the store's changes."""

    def __init__(self, core, link: GcsLink) -> None:
        self.core = core
        self.link = link
        self._queue: list[int] = []  # indices of a PARAM_REQUEST_LIST still to send
        self._changed: set[str] = set()  # parameters changed by anyone since the last tick
        self._changed_lock = threading.Lock()
        self._unsubscribe = core.params.subscribe(self._on_change)

    def handlers(self) -> dict:
        return {"PARAM_REQUEST_LIST": self._on_request_list, "PARAM_REQUEST_READ": self._on_request_read,
                "PARAM_SET": self._on_set}

    @property
    def sending(self) -> bool:
        """A list is being sent (the link ticks faster until it is done)."""
        return bool(self._queue)

    def tick(self) -> None:
        """Echo the changes since the last tick, then the next values of a list being sent."""
        self._changes()
        self._send_queue()

    def close(self) -> None:
        try:
            self._unsubscribe()
        except Exception:
            pass

    # --- sending ---------------------------------------------------------------------------------
    def _on_change(self, name, old, new) -> None:  # in the thread that changed it (the loop's)
        with self._changed_lock:
            self._changed.add(name)

    def _msg(self, index: int):
        store = self.core.params
        return gs.param_value(store.by_index(index), index, len(store))

    def _send(self, name: str) -> None:
        self.link.reply(self._msg(self.core.params.index_of(name)))

    def _changes(self) -> None:
        if not self._changed:
            return
        with self._changed_lock:
            names, self._changed = self._changed, set()
        for name in names:
            self._send(name)  # broadcast changes made by anyone (zenoh, CLI, this link)

    def _send_queue(self) -> None:
        q = self._queue
        for _ in range(min(PARAMS_PER_TICK, len(q))):
            self.link.reply(self._msg(q.pop(0)))

    # --- receiving -------------------------------------------------------------------------------
    def _on_request_list(self, m) -> None:
        if self.link.for_us(m):
            self._queue = list(range(len(self.core.params)))  # a new request restarts the list

    def _on_request_read(self, m) -> None:
        link = self.link
        if not link.for_us(m):
            return
        store = self.core.params
        if m.param_index >= 0:
            if m.param_index >= len(store):
                link.stats.extra["param_unknown"] += 1
                return
            link.reply(self._msg(m.param_index))
            return
        if m.param_id not in store:
            link.stats.extra["param_unknown"] += 1
            return
        self._send(m.param_id)

    def _on_set(self, m) -> None:
        link = self.link
        if not link.for_us(m):
            return
        name = m.param_id
        store = self.core.params
        if name not in store:
            link.stats.extra["param_unknown"] += 1
            link.text(M.MAV_SEVERITY_WARNING, f"param set refused: unknown parameter {name[:16]!r}",
                      key="param-unknown")
            return
        d = store.definition(name)
        value = gs.from_wire_float(float(m.param_value))
        if d.type == "int" and math.isfinite(value) and value == math.floor(value):
            value = int(value)
        link.stats.extra["param_sets"] += 1

        def done(result, error, name=name):
            if error is not None:
                link.stats.extra["param_sets_refused"] += 1
                link.text(M.MAV_SEVERITY_WARNING, f"{error}", key=f"param-{name}")
            with self._changed_lock:
                self._changed.discard(name)
            self._send(name)  # the new value, or the unchanged one when refused

        if not link.submit("param_set", done, name=name, value=value):
            done(None, f"{name}: too many requests on this link, try again")
