"""The parameter microservice of the MAVLink ground-station link: PARAM_REQUEST_LIST (the whole table, a
few PARAM_VALUEs per tick), PARAM_REQUEST_READ, PARAM_SET through the core's one command path, PARAM_ERROR
for every refusal, and the echo of every change, whoever made it (zenoh, the CLI, this link).

Encoding. Every PARAM_VALUE is MAV_PARAM_TYPE_REAL32, an ``int`` parameter as its whole value
(autopilot/links/mavlink_gcs/streams.py). A PARAM_SET is read by its ``param_type``: REAL32 carries the value as a
float; an integer type (INT8 .. UINT32) carries an integer either C-cast (the integer as a float) or
bytewise (its bytes in the float field), and :func:`set_value` tells them apart by the float's exponent
bits (see there), so that every integer from -2**23 to 2**23 - 1 is read right in either encoding. A
64-bit or unknown type is refused (TYPE_UNSUPPORTED).

Refusals. A set or a read that is refused is answered with PARAM_ERROR first, then (a set) the echo of the
value in force, which the protocol still asks for and older clients (MAVProxy) wait on, with the reason as
STATUSTEXT. The code:

* ``DOES_NOT_EXIST``: an unknown name, or an index out of the table;
* ``VALUE_OUT_OF_RANGE``: a value its declaration refuses (not a number, not finite, out of range, a
  fraction for an ``int``), and a value that passes that check but does not bind with the other values
  at the step boundary (``SAC_KP 0`` leaves no bound of the adaptive gain): the accepted range of a
  parameter is narrowed by the others, the caller is entitled to set it, and another value (or another
  value of the parameter it binds with) is what fixes it, as for any value out of range;
* ``PERMISSION_DENIED``: a change the vehicle's state forbids (an estimator parameter while armed), and a
  set over the link's rate limit (nothing was queued: this caller may not set more just now);
* ``TYPE_UNSUPPORTED``: a ``param_type`` that is not REAL32 or a 32-bit or narrower integer.

A set the control loop has not applied within the link's time-out gets no PARAM_ERROR: it is still
queued and may yet apply (its echo is then broadcast), so only the echo of the value in force is sent, and
a client resends as it does for a lost set. No parameter is read-only, so READ_ONLY is never sent.
"""

from __future__ import annotations

import math
import struct
import threading
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.commands import CommandError
from autopilot.links.mavlink_gcs import streams as gs
from autopilot.params import ParamError, check_value

if TYPE_CHECKING:
    from autopilot.links.mavlink_gcs.port import GcsPort

M = mavlink

PARAMS_PER_TICK = 8  # PARAM_VALUEs of a full list sent in one tick
#: MAV_PARAM_ERROR_TYPE_UNSUPPORTED of MAVLink's common.xml (pymavlink 2.4 names codes up to 5 only)
MAV_PARAM_ERROR_TYPE_UNSUPPORTED = 6

#: The integer parameter types, with the struct format of their bytes at the start of the value field.
INT_TYPES: dict[int, str] = {
    M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b", M.MAV_PARAM_TYPE_UINT16: "<H",
    M.MAV_PARAM_TYPE_INT16: "<h", M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i",
}


class UnsupportedType(ValueError):
    """A PARAM_SET whose ``param_type`` the link does not read (64-bit, or not a MAV_PARAM_TYPE)."""


def raw_value(m) -> bytes:
    """The 4 bytes of a PARAM_SET's ``param_value`` as they travelled.

    Read from the frame rather than from pymavlink's float: a bytewise integer may be a signalling NaN,
    which a round trip through a Python float can change. ``param_value`` is the first field of the
    payload; MAVLink 2 drops trailing zero bytes, which are put back here.
    """
    buf = bytes(m.get_msgbuf() or b"")
    if len(buf) >= 10 and buf[0] == 0xFD:
        payload = buf[10:10 + buf[1]]
    elif len(buf) >= 6 and buf[0] == 0xFE:
        payload = buf[6:6 + buf[1]]
    else:  # a message built here, not received
        return struct.pack("<f", m.param_value)
    return (payload[:4] + bytes(4))[:4]


def set_value(param_type: int, raw: bytes) -> float | int:
    """The number a PARAM_SET's 4-byte value field carries, read by its ``param_type``.

    REAL32: the float, as its shortest decimal (:func:`streams.from_wire_float`). An integer type:
    bytewise when the field, taken as a float32, is a positive subnormal number, an infinity or a NaN
    (exponent bits all 0 with a non-zero value and no sign, or all 1), else C-cast. The two encodings then
    never meet for integers from -2**23 to 2**23 - 1: bytewise, 1 .. 2**23 - 1 are positive subnormals and
    -2**23 .. -1 are -inf and negative NaNs, while a C-cast integer other than 0 is a normal float32, and 0
    (or -0.0) is 0 either way. Larger integers are taken C-cast; no parameter reaches them. A narrower type
    (8 or 16 bits) takes its bytes from the start of the field, whether the rest is zero or sign-extended.
    A C-cast value may be a fraction: the parameter's own check refuses it.

    Raises
    ------
    UnsupportedType
        ``param_type`` is not REAL32 nor one of :data:`INT_TYPES`.
    """
    if len(raw) != 4:
        raise ValueError(f"a parameter value field has 4 bytes, not {len(raw)}")
    if param_type == M.MAV_PARAM_TYPE_REAL32:
        return gs.from_wire_float(struct.unpack("<f", raw)[0])
    fmt = INT_TYPES.get(param_type)
    if fmt is None:
        raise UnsupportedType(f"param_type {param_type} is not read; accepted: REAL32 (9), or an integer "
                              "type of at most 32 bits (1 .. 6)")
    bits = int.from_bytes(raw, "little")
    exponent, negative = (bits >> 23) & 0xFF, bool(bits >> 31)
    if exponent == 0xFF or (exponent == 0 and bits != 0 and not negative):
        return struct.unpack_from(fmt, raw)[0]  # bytewise
    x = struct.unpack("<f", raw)[0]  # C-cast
    return int(x) if x == math.floor(x) else x


class ParamProtocol:
    """The parameter protocol of one link; call :meth:`close` to stop listening to the store's changes."""

    def __init__(self, core, link: GcsPort) -> None:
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

    def _error(self, m, name: str, index: int, code: int) -> None:
        """PARAM_ERROR to the sender of ``m``."""
        self.link.reply(gs.param_error(m.get_srcSystem(), m.get_srcComponent(), name, index, code))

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
                self._error(m, "", m.param_index, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            link.reply(self._msg(m.param_index))
            return
        if m.param_id not in store:
            link.stats.extra["param_unknown"] += 1
            self._error(m, m.param_id, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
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
            self._error(m, name, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            link.text(M.MAV_SEVERITY_WARNING, f"param set refused: unknown parameter {name[:16]!r}",
                      key="param-unknown")
            return
        link.stats.extra["param_sets"] += 1

        def refuse(code: int | None, reason: str) -> None:
            link.stats.extra["param_sets_refused"] += 1
            if code is not None:
                self._error(m, name, -1, code)
            link.text(M.MAV_SEVERITY_WARNING, reason, key=f"param-{name}")
            self._echo(name)

        d = store.definition(name)
        try:
            value = set_value(m.param_type, raw_value(m))
            if d.type == "int" and isinstance(value, float) and math.isfinite(value) and value == math.floor(value):
                value = int(value)
            check_value(d, value)  # the declaration's check, as the core makes it: a clear code at once
        except UnsupportedType as e:
            refuse(MAV_PARAM_ERROR_TYPE_UNSUPPORTED, f"{name}: {e}")
            return
        except ParamError as e:
            refuse(M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, str(e))
            return

        def done(result, error, refusal=None, name=name):
            if error is None:
                self._echo(name)  # the new value
            elif error == link.TIMED_OUT:
                refuse(None, f"{name}: {error}")  # still queued: it may apply yet (module docstring)
            elif refusal == CommandError.STATE:  # not while the vehicle is as it is (an EST_* value when armed)
                refuse(M.MAV_PARAM_ERROR_PERMISSION_DENIED, error)
            else:  # a value that passed its declaration's check but does not bind with the rest
                refuse(M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, error)

        if not link.submit("param_set", done, name=name, value=value):
            refuse(M.MAV_PARAM_ERROR_PERMISSION_DENIED, f"{name}: too many requests on this link, try again")

    def _echo(self, name: str) -> None:
        """The value in force, once (a pending broadcast of the same change is dropped)."""
        with self._changed_lock:
            self._changed.discard(name)
        self._send(name)
