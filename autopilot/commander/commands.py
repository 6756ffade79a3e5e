"""The one path of commands into the core (from zenoh, the MAVLink GCS link, the CLI): validated when they
arrive, applied at a step boundary, logged, and acknowledged only once applied.

:class:`CommandBus` owns the queue, the validation of what can be validated at once, and the log; the core
gives it the function that applies a command (``apply(kind, args) -> result``). Nothing a command carries
can leave :meth:`CommandBus.process` by an exception: a command that fails is refused with its reason.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from autopilot.params import ParamError, ParamStore, check_value
from autopilot.params.binding import BindError, BindingNotReady
from plumbing.bounded_log import BoundedLog
from protocols import channels as ch
from protocols.kinds import CONTROLLER_KINDS
from protocols.zenoh_keys import COMMAND_ARGS

#: Commands kept in the command log (the newest; every one is counted and printed at most 10 a second)
LOG_ENTRIES = 10_000

#: The commands (and what each takes: ``protocols.zenoh_keys.COMMAND_ARGS``, declared once for every source).
KINDS: tuple[str, ...] = tuple(COMMAND_ARGS)


class CommandError(ValueError):
    """A refused command; the message says why, and ``kind`` what a ground station can do about it (the
    MAVLink link answers by it, ``docs/protocol.md``): ``VALUE``, the request is not accepted as it stands
    (a value out of range, one that does not bind); ``STATE``, not in the vehicle's present state (armed,
    in flight, on the ground): the same request may pass once the state changes; ``NOT_YET``, a check that
    passes by itself in time (the estimator's alignment, a GPS fix)."""

    VALUE, STATE, NOT_YET = "value", "state", "not_yet"

    def __init__(self, message: str, kind: str = VALUE) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass
class Pending:
    """A command waiting for the next step boundary; ``done`` is set with ``result`` or ``error``."""

    kind: str
    args: dict
    source: str
    done: threading.Event = field(default_factory=threading.Event)
    result: object = None
    error: str | None = None
    refusal: str | None = None  # with an error: its CommandError kind

    def wait(self, timeout: float) -> object:
        if not self.done.wait(timeout):
            raise TimeoutError(f"command {self.kind} was not applied within {timeout:g} s (is the loop running?)")
        if self.error is not None:
            raise CommandError(self.error, self.refusal or CommandError.VALUE)
        return self.result


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def shown(x: float) -> str:
    """A number as short as ``:g`` writes it, or in full where that would change it (120.0000001 is not 120)."""
    text = f"{x:g}"
    return text if float(text) == x else repr(x)


def _height(what: str, h: float, params: ParamStore) -> None:
    """A height above home that a setpoint or a takeoff asks for, against the envelope: above the ground under
    home (heights are above home: the ground there is 0 m) and at most the ceiling ``NAV_HGT_MAX``."""
    ceiling = params.get("NAV_HGT_MAX")
    if h <= 0.0:
        low = ("at or below the ground under home" if what == "setpoint" else "not above home")
        land = "; to land, vtav gcs land (MAV_CMD_NAV_LAND)" if what == "setpoint" else ""
        raise CommandError(f"{what} height_m = {shown(h)} m refused: {low}; accepted: 0 < height_m <= "
                           f"NAV_HGT_MAX = {shown(ceiling)} m{land}")
    if h > ceiling:
        raise CommandError(f"{what} height_m = {shown(h)} m refused: above the ceiling NAV_HGT_MAX = "
                           f"{shown(ceiling)} m; accepted: 0 < height_m <= {shown(ceiling)} m")


def _tilt(key: str, v: float, params: ParamStore) -> None:
    """An attitude setpoint below the attitude limit while the attitude failsafe is on (``FS_ATT_EN``): one at or
    beyond ``FS_ATT_MAX`` would trip it (and land the vehicle, ``FS_ACTION``)."""
    limit = params.get("FS_ATT_MAX")
    if params.get("FS_ATT_EN") and abs(v) >= limit:
        raise CommandError(f"setpoint {key} = {shown(v)} rad refused: beyond the attitude limit, the attitude failsafe "
                           f"trips at FS_ATT_MAX = {shown(limit)} rad; accepted: |{key}| < {shown(limit)} rad")


def validate(kind: str, a: dict, params: ParamStore, height_hold: bool) -> None:
    """Raise :class:`CommandError` (or :class:`ParamError`) with the reason when ``kind(a)`` is not
    accepted as it stands: its values, and the vehicle's envelope (a height between the ground under home and
    the ceiling ``NAV_HGT_MAX``, a tilt below the attitude limit); binding the result is the step boundary's job.
    Every interface (zenoh, the MAVLink link) submits here, so each refuses the same, with this reason."""
    if kind == "param_set":
        name = a.get("name")
        if not isinstance(name, str):
            raise CommandError(f"parameter name {name!r} is not accepted; accepted: a parameter name (text)")
        check_value(params.definition(name), a.get("value"))  # unknown names: ParamError with close matches
    elif kind == "controller":
        if a.get("kind") not in CONTROLLER_KINDS:
            raise CommandError(f"controller {a.get('kind')!r} is not known; accepted: {', '.join(CONTROLLER_KINDS)}")
    elif kind == "setpoint":
        lim = ch.SETPOINT_MAX_TILT_RAD
        for key in ("roll_rad", "pitch_rad"):
            v = a.get(key)
            if v is not None and not (_number(v) and abs(v) <= lim):
                raise CommandError(f"setpoint {key} = {v!r} is not accepted; accepted: a number within +-{lim} rad")
            if v is not None:
                _tilt(key, v, params)
        h = a.get("height_m")
        if h is not None:
            if not _number(h):
                raise CommandError(f"setpoint height_m = {h!r} is not accepted; accepted: a finite number")
            if not height_hold:
                raise CommandError("setpoint height_m refused: height hold is off (set HGT_HOLD_EN = 1)")
            _height("setpoint", h, params)
    elif kind == "takeoff":
        h = a.get("height_m")
        if h is None:
            default, ceiling = params.get("NAV_TKO_HGT"), params.get("NAV_HGT_MAX")
            if default > ceiling:
                raise CommandError(f"takeoff refused: its height NAV_TKO_HGT = {shown(default)} m is above the "
                                   f"ceiling NAV_HGT_MAX = {shown(ceiling)} m; give a height, or lower NAV_TKO_HGT")
        elif not _number(h):
            raise CommandError(f"takeoff height_m = {h!r} is not accepted; accepted: a number of metres above "
                               "home, 0 < height_m <= NAV_HGT_MAX")
        else:
            _height("takeoff", h, params)
    elif kind == "disarm":
        if not isinstance(a.get("force", False), bool):
            raise CommandError(f"disarm force = {a.get('force')!r} is not accepted; accepted: true or false")
    elif kind not in KINDS:
        raise CommandError(f"command {kind!r} is not known; accepted: {', '.join(KINDS)}")


class CommandBus:
    """Queue, log and counters of the commands; ``apply(kind, args)`` is called at each step boundary.

    Parameters
    ----------
    check : callable
        ``check(kind, args)`` raises with the reason when a command is not accepted as it stands.
    apply : callable
        ``apply(kind, args) -> result`` at the step boundary; raises with the reason of a refusal.
    prepare : callable, optional
        ``prepare(kind, args)`` on the submitter's thread, for work the boundary should find done
        (the binding of a parameter change); its errors are ignored (the boundary decides).
    """

    def __init__(self, check: Callable, apply: Callable, prepare: Callable | None = None, say=print) -> None:
        self._check, self._apply, self._prepare, self.say = check, apply, prepare, say
        self._queue: queue.SimpleQueue[Pending] = queue.SimpleQueue()
        self._held: Pending | None = None  # the next command, waiting for its binding (real time)
        # (t_s, source, kind, args, "ok" or the reason): the newest LOG_ENTRIES, the older ones counted
        self.log = BoundedLog(LOG_ENTRIES)
        self.refused = 0
        self.source: str | None = None  # the source of the command being applied (None between commands)
        self._said = [0.0, 0, 0]  # rate limit of command messages: window start, count, suppressed

    def submit(self, kind: str, /, source: str = "local", **args) -> Pending:
        """Queue a command for the next step boundary; obviously bad input is refused here at once."""
        p = Pending(kind, args, source)
        try:
            self._check(kind, args)
        except (CommandError, ParamError) as e:
            p.error, p.refusal = str(e), getattr(e, "kind", CommandError.VALUE)
            p.done.set()
            return p
        if self._prepare is not None:
            try:
                self._prepare(kind, args)
            except Exception:  # the step boundary decides and says why
                pass
        self._queue.put(p)
        return p

    def put(self, p: Pending) -> None:
        """Queue a command as it is, without the checks of :meth:`submit` (the boundary checks again)."""
        self._queue.put(p)

    def empty(self) -> bool:
        return self._held is None and self._queue.empty()

    def process(self, t_s: float) -> None:
        """Apply every queued command, in order, and log it."""
        while True:
            if self._held is not None:
                p, self._held = self._held, None
            else:
                try:
                    p = self._queue.get_nowait()
                except queue.Empty:
                    return
            try:
                self._check(p.kind, p.args)  # again: the state may have changed since it was queued
                self.source = p.source
                p.result = self._apply(p.kind, p.args)
            except BindingNotReady:  # its binding is being made off the loop: it and those after it wait
                self._held = p
                return
            except (CommandError, ParamError, BindError) as e:
                p.error, p.refusal = str(e), getattr(e, "kind", CommandError.VALUE)
            except Exception as e:  # a defect, not the operator's fault: refused all the same, the loop goes on
                p.error = f"internal error while applying {p.kind}: {type(e).__name__}: {e}"
                p.refusal = CommandError.VALUE
            finally:
                self.source = None
            if p.error is not None:
                self.refused += 1
            self.log.append((t_s, p.source, p.kind, dict(p.args), p.error or "ok"))
            self._say(f"t={t_s:.3f} s {p.source}: {p.kind} {p.args} -> {p.error or 'ok'}")
            p.done.set()

    def _say(self, text: str) -> None:
        """Every command is in the log; at most 10 a second are also printed."""
        now = time.monotonic()
        w = self._said
        if now - w[0] > 1.0:
            if w[2]:
                self.say(f"({w[2]} more commands applied; all are in the command log)")
            w[0], w[1], w[2] = now, 0, 0
        if w[1] < 10:
            w[1] += 1
            self.say(text)
        else:
            w[2] += 1
