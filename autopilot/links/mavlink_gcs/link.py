"""The standard MAVLink 2 ground-station link (QGroundControl, MAVProxy, pymavlink scripts): the shell.

Separate from the simulator link, on its own thread and socket: ``udpout:HOST:PORT`` (default
``udpout:127.0.0.1:14550`` + instance, as PX4 SITL) sends to the ground station and takes its replies on
the socket it sends from; ``udpin:HOST:PORT`` listens and answers whoever spoke last. What it streams,
answers and refuses is in docs/protocol.md (section MAVLink).

This module is the shell: the thread and its bounded tick, the dispatch of what is received, STATUSTEXT,
and what may reach the core from the link. Each microservice is its own room with its own state, composed
by :class:`GcsLink`: heartbeat and streams (rates.py), parameters (params.py),
commands (commands.py), attitude setpoints (setpoints.py), modes and offboard (modes.py), each
typed against the port it may use of this shell (port.py), not against this class; the messages are built
by streams.py and position.py. With a ``tlog`` path, every frame sent and every
frame accepted is recorded there in the .tlog format (``gcs.tlog`` in the log dir), readable by
``mavlogdump.py`` and MAVExplorer.

Everything the ground station asks of the vehicle goes through ``core.submit`` (the one validated path,
applied at a step boundary); the thread never waits on it, it polls the pending commands each tick and
answers when they are done. Reads of the core are its status and its latest record. Bad input is counted
in ``self.stats`` (a ``LinkStats``), never raised; the thread's work per tick is bounded in time so a flood
cannot hold the interpreter lock long enough to delay the control loop.
"""

from __future__ import annotations

import select
import threading
import time
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.battery import describe
from autopilot.links.mavlink_gcs import streams as gs
from autopilot.links.mavlink_gcs.commands import Commands
from autopilot.links.mavlink_gcs.modes import Modes
from autopilot.links.mavlink_gcs.params import ParamProtocol
from autopilot.links.mavlink_gcs.rates import StreamRates
from autopilot.links.mavlink_gcs.setpoints import Setpoints
from protocols.addresses import AUTOPILOT_COMPONENT_ID
from protocols.kinds import BatteryLevel
from protocols.mavlink_link import UDP_MAX, MavlinkLink, TlogWriter

M = mavlink

# per-tick work bounds (the GIL: the control loop waits at most about one burst)
TICK_MAX_S = 0.010  # the thread wakes at least this often
DECODE_BUDGET_S = 0.0006  # time to spend decoding datagrams in one tick
DECODE_MAX = 32  # datagrams decoded in one tick at most
DECODE_MIN = 4  # datagrams decoded in one tick whatever they cost
FLOOD_DATAGRAMS = 256  # datagrams decoded without the socket running empty before the rest is dropped
DISCARD_BUDGET_S = 0.0003  # then read-and-drop (counted as rate_limited) for at most this long
REST_S = 0.002  # after a tick that hit its budget, sleep this long

# what may reach the core from this link: a token bucket, and a bound on outstanding commands
SUBMIT_BURST = 64
SUBMIT_RATE_HZ = 30.0
MAX_OUTSTANDING = 16
COMMAND_TIMEOUT_S = 3.0
TEXT_MIN_GAP_S = 0.5  # the same refusal text at most this often

TIMED_OUT = f"not applied within {COMMAND_TIMEOUT_S:g} s (is the control loop running?)"
#: STATUSTEXT severity of a change to each battery level (none for unknown)
BATTERY_SEVERITY = {BatteryLevel.OK: M.MAV_SEVERITY_NOTICE, BatteryLevel.LOW: M.MAV_SEVERITY_WARNING,
                    BatteryLevel.CRITICAL: M.MAV_SEVERITY_CRITICAL, BatteryLevel.EMPTY: M.MAV_SEVERITY_EMERGENCY}


@dataclass
class _Waiting:
    pending: Any
    deadline: float
    done: Any  # callable(result, error: str | None)


class GcsLink:
    """The ground-station link of one vehicle; call :meth:`close` to stop its thread and socket."""

    #: the error a submission's ``done`` gets when the loop did not apply it within COMMAND_TIMEOUT_S
    TIMED_OUT = TIMED_OUT

    def __init__(self, core, loop, *, url: str, system_id: int, signing_key: bytes | None = None,
                 say=print, component_id: int = AUTOPILOT_COMPONENT_ID, start: bool = True,
                 tlog: str | None = None, secure: bool = False, unsigned_asked: bool = False) -> None:
        self.core = core
        self.loop = loop
        self.say = say
        self.system_id = system_id
        self.component_id = component_id
        # a secure vehicle (secure zenoh) whose link runs unsigned only because --mavlink-unsigned asked: a forced
        # disarm in flight over it is refused (autopilot/links/mavlink_gcs/commands.py)
        self.secure = secure
        self.unsigned_asked = unsigned_asked and signing_key is None
        self.link = MavlinkLink(url, system_id, component_id, signing_key=signing_key)
        if tlog:  # once the link is open, so a link that cannot open leaves no file behind
            try:
                self.link.tlog = TlogWriter(tlog)  # the link records what it accepts and closes it with itself
            except OSError:
                self.link.close()
                raise
        self.stats = self.link.stats
        for k in ("rate_limited", "not_for_us", "handler_errors", "stream_errors", "param_unknown",
                  "commands", "commands_refused", "param_sets", "param_sets_refused", "setpoints",
                  "setpoints_refused", "ticks", "ticks_over_5ms", "tick_cpu_max_us", "cpu_ms"):
            self.stats.extra[k] = 0
        self.t0 = time.monotonic()
        self.stop = threading.Event()
        self._waiting: list[_Waiting] = []
        self._tokens = float(SUBMIT_BURST)
        self._tokens_t = self.t0
        self._texts_sent: dict[str, float] = {}
        self._chunk_id = 0
        self._seen = self._state_now()
        self._bound_seen = core.bound_notices.total  # the bound's notices sent as STATUSTEXT so far
        self._errors_said = 0
        self._peer_told = False
        self._backlog = 0  # datagrams decoded since the socket was last found empty
        # the microservices, each with its own state
        self.streams = StreamRates(core, loop, self)
        self.parameters = ParamProtocol(core, self)
        self.commands = Commands(self, self.streams)
        self.setpoints = Setpoints(self)
        self.modes = Modes(self)
        self._handlers = {**self.parameters.handlers(), **self.commands.handlers(), **self.setpoints.handlers(),
                          "TIMESYNC": self._on_timesync, "PING": self._on_ping,
                          "MISSION_REQUEST_LIST": self._on_mission_request_list, "FILE_TRANSFER_PROTOCOL": self._on_ftp}
        self._thread = threading.Thread(target=self._run, name="gcs-mavlink", daemon=True)
        signing = ", signed" if signing_key is not None else (
            ", UNSIGNED (--mavlink-unsigned)" if self.unsigned_asked else "")
        logged = f", recorded in {tlog}" if tlog else ""
        say(f"MAVLink GCS link {url} (system {system_id}, component {component_id}{signing}), "
            f"local {self.link.local_address[0]}:{self.link.local_address[1]}{logged}")
        if start:
            self._thread.start()

    # --- life cycle ------------------------------------------------------------------------------
    @property
    def signed(self) -> bool:
        """MAVLink 2 signing on: frames sent are signed, unsigned or badly signed ones refused and counted."""
        return self.link.signing

    def status(self) -> dict:
        """What the zenoh status says of this link (its ``mavlink`` field; any thread): where it sends, whether it
        signs, whether it is unsigned because ``--mavlink-unsigned`` asked, and its counters."""
        s = self.stats
        return {"url": self.link.url, "signed": self.signed, "unsigned_asked": self.unsigned_asked,
                "unsigned_refused": s.unsigned_refused, "messages_in": s.messages_in, "dropped": s.dropped,
                "commands_refused": s.extra["commands_refused"], "param_sets_refused": s.extra["param_sets_refused"]}

    def close(self) -> None:
        self.stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.parameters.close()
        s = self.stats
        extra = ", ".join(f"{k} {v}" for k, v in s.extra.items())
        self.say(f"MAVLink GCS link closed: {s.messages_in} messages in, {s.datagrams_out} out; refused "
                 f"{s.dropped} (bad_crc {s.bad_crc}, malformed {s.malformed}, unknown {s.unknown_message}, "
                 f"unsigned {s.unsigned_refused}); {extra}")
        self.link.close()

    def _run(self) -> None:
        ticks = 0
        extra = self.stats.extra
        self._tell_notices()
        while not self.stop.is_set():
            c0 = time.thread_time()
            try:
                busy = self.tick()
            except Exception as e:  # never let the link thread die; count and go on
                busy = True
                self.count_error("handler_errors", e)
            # the CPU time of one tick bounds how long the control loop can wait for the GIL because of us
            used_us = int((time.thread_time() - c0) * 1e6)
            ticks += 1
            extra["ticks"] = ticks
            if ticks > 20:  # after the warm-up
                extra["tick_cpu_max_us"] = max(extra["tick_cpu_max_us"], used_us)
                if used_us > 5000:  # CPython's switch interval (a garbage collection may land in a tick)
                    extra["ticks_over_5ms"] += 1
            extra["cpu_ms"] = int(time.thread_time() * 1e3)
            if busy:
                self.stop.wait(REST_S)


    def tick(self, wait: bool = True) -> bool:
        """One round: read (bounded), answer what finished, stream what is due. True when over budget."""
        now = time.monotonic()
        timeout = 0.0
        if wait:
            due = self.streams.next_due()
            if due is None:
                due = now + TICK_MAX_S
            timeout = max(0.0, min(TICK_MAX_S, due - now))
            if self.parameters.sending or self._waiting:
                timeout = min(timeout, 0.002)
        busy = False
        try:
            ready, _, _ = select.select([self.link.sock], [], [], timeout)
        except (OSError, ValueError):
            return True
        if ready:
            busy = self._read()
        now = time.monotonic()
        self._poll_waiting(now)
        self.setpoints.tick()
        self.modes.tick(now)
        self.parameters.tick()
        self._watch_state()
        self.streams.tick(now)
        return busy

    # --- receiving -------------------------------------------------------------------------------
    def _read(self) -> bool:
        """Decode what is waiting, within the tick's budget; True when more is left waiting.

        At least DECODE_MIN datagrams are decoded whatever they cost. Only when datagrams have been left
        waiting tick after tick for more than FLOOD_DATAGRAMS of them (a flood, not a burst such as a
        parameter upload) is the rest read and dropped, for a bounded time, and counted as
        ``rate_limited``; otherwise it waits in the socket for the next tick.
        """
        t0 = time.perf_counter()
        n = 0
        while n < DECODE_MAX and (n < DECODE_MIN or time.perf_counter() - t0 < DECODE_BUDGET_S):
            msgs = self.link.recv_nowait()
            if msgs is None:
                self._backlog = 0
                return False
            n += 1
            for m in msgs:
                try:
                    self._handle(m)
                except Exception as e:
                    self.count_error("handler_errors", e)
        self._backlog += n
        if self._backlog < FLOOD_DATAGRAMS:
            return True
        t1 = time.perf_counter()
        sock = self.link.sock
        while time.perf_counter() - t1 < DISCARD_BUDGET_S:
            try:
                sock.recvfrom(UDP_MAX)
            except OSError:  # BlockingIOError: nothing left
                self._backlog = 0
                return True
            self.stats.datagrams_in += 1
            self.stats.extra["rate_limited"] += 1
        return True

    def _tell_notices(self) -> None:
        """The start-up warnings (saved parameters set aside) as STATUSTEXT: at start, and again to the
        first ground station heard."""
        for text in self.core.status().notices:
            self.text(M.MAV_SEVERITY_WARNING, text)

    def _handle(self, m) -> None:
        if not self._peer_told:
            self._peer_told = True
            self._tell_notices()
        t = m.get_type()
        h = self._handlers.get(t)
        if h is not None:
            h(m)

    # --- what the microservices use --------------------------------------------------------------
    def for_us(self, m) -> bool:
        """Addressed to this vehicle (or to all) and to its autopilot (or to all components); else counted."""
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok = ts in (0, self.system_id) and tc in (0, self.component_id)
        if not ok:
            self.stats.extra["not_for_us"] += 1
        return ok

    def reply(self, *msgs) -> None:
        """Send each message in its own datagram (recorded in the tlog, received ones are by the link)."""
        link = self.link
        for msg in msgs:
            link.send_frames([link.pack(msg)])

    def text(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT to the ground station; with ``key``, the same key at most every TEXT_MIN_GAP_S."""
        if key is not None:
            now = time.monotonic()
            if now - self._texts_sent.get(key, -1e9) < TEXT_MIN_GAP_S:
                return
            self._texts_sent[key] = now
            if len(self._texts_sent) > 256:
                self._texts_sent.clear()
        self._chunk_id = self._chunk_id % 65535 + 1
        self.reply(*gs.statustext(severity, text, self._chunk_id))

    def count_error(self, key: str, e: Exception) -> None:
        self.stats.extra[key] = self.stats.extra.get(key, 0) + 1
        if self._errors_said < 5:
            self._errors_said += 1
            self.say(f"MAVLink GCS link: {key}: {type(e).__name__}: {e}")

    # --- submissions to the core -----------------------------------------------------------------
    def _take_token(self) -> bool:
        now = time.monotonic()
        self._tokens = min(SUBMIT_BURST, self._tokens + (now - self._tokens_t) * SUBMIT_RATE_HZ)
        self._tokens_t = now
        if self._tokens < 1.0 or len(self._waiting) >= MAX_OUTSTANDING:
            return False
        self._tokens -= 1.0
        return True

    def submit(self, kind: str, done, /, **args) -> bool:
        """Queue a command in the core; ``done(result, error, refusal)`` is called from this thread when applied
        (``refusal``: the CommandError kind of an error), or with TIMED_OUT when it was not within
        COMMAND_TIMEOUT_S. False (nothing queued) when the link has
        submitted too much or too many are outstanding."""
        if not self._take_token():
            return False
        p = self.core.submit(kind, source="mavlink", **args)
        self._waiting.append(_Waiting(p, time.monotonic() + COMMAND_TIMEOUT_S, done))
        return True

    def _poll_waiting(self, now: float) -> None:
        if not self._waiting:
            return
        still = []
        for w in self._waiting:
            p = w.pending
            try:
                if p.done.is_set():
                    w.done(p.result, p.error, p.refusal)
                elif now > w.deadline:
                    w.done(None, TIMED_OUT, None)
                else:
                    still.append(w)
            except Exception as e:
                self.count_error("handler_errors", e)
        self._waiting = still

    # --- state changes as STATUSTEXT --------------------------------------------------------------
    def _state_now(self) -> tuple:
        return self.core.state()  # every tick: the four things watched, not the whole status

    def _watch_state(self) -> None:
        notices = self.core.bound_notices
        if notices.total != self._bound_seen:  # the adaptive gain's bound lowered or restored, an outage
            new = min(notices.total - self._bound_seen, len(notices))
            self._bound_seen = notices.total
            for text in list(notices)[-new:][-5:]:  # the newest few: a STATUSTEXT is for a person to read
                self.text(M.MAV_SEVERITY_WARNING, text)
        now = self._state_now()
        if now == self._seen:
            return
        armed, fs, phase, battery = now
        was_armed, was_fs, was_phase, was_battery = self._seen
        self._seen = now
        if armed != was_armed:
            self.text(M.MAV_SEVERITY_INFO, "armed" if armed else "disarmed")
        for name in fs:
            if name not in was_fs:
                self.text(M.MAV_SEVERITY_CRITICAL, f"failsafe {name} entered")
        for name in was_fs:
            if name not in fs:
                self.text(M.MAV_SEVERITY_NOTICE, f"failsafe {name} cleared")
        if phase != was_phase:
            from protocols.channels import PHASE_NAMES

            self.text(M.MAV_SEVERITY_INFO, f"simulator phase: {PHASE_NAMES.get(phase, phase)}")
        if battery != was_battery and battery in BATTERY_SEVERITY:  # with the numbers of the report that changed it
            self.text(BATTERY_SEVERITY[battery], describe(self.core.status().battery))

    # --- small protocol courtesies ---------------------------------------------------------------
    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.reply(M.MAVLink_timesync_message(time.monotonic_ns(), m.ts1))

    def _on_ping(self, m) -> None:
        """The ping protocol: a PING with target_system 0 is a request, answered with its time_usec and seq
        to its sender; one addressed to us would answer a ping of ours, and we send none."""
        if m.target_system == 0:
            self.reply(gs.ping_reply(m))

    def _on_mission_request_list(self, m) -> None:
        if self.for_us(m):  # no missions: an empty list, so a GCS does not wait for one
            self.reply(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                       getattr(m, "mission_type", 0)))

    def _on_ftp(self, m) -> None:
        if self.for_us(m):
            msg = gs.ftp_nak(m, m.get_srcSystem(), m.get_srcComponent())
            if msg is not None:
                self.reply(msg)
