"""The standard MAVLink 2 ground-station link (QGroundControl, MAVProxy, pymavlink scripts).

Separate from the simulator link, on its own thread and socket: ``udpout:HOST:PORT`` (default
``udpout:127.0.0.1:14550`` + instance, as PX4 SITL) sends to the ground station and takes its replies on
the socket it sends from; ``udpin:HOST:PORT`` listens and answers whoever spoke last. What it streams,
answers and refuses is in docs/protocol.md (section MAVLink).

Everything the ground station asks of the vehicle goes through ``core.submit`` (the one validated path,
applied at a step boundary); the thread never waits on it, it polls the pending commands each tick and
answers when they are done. Reads of the core are plain attribute reads (see autopilot/gcs_streams.py).
Bad input is counted in ``self.stats`` (a ``LinkStats``), never raised; the thread's work per tick is
bounded in time so a flood cannot hold the interpreter lock long enough to delay the control loop.
"""

from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot import gcs_streams as gs
from protocols.addresses import AUTOPILOT_COMPONENT_ID
from protocols.frames import quat_to_euler
from protocols.mavlink_link import UDP_MAX, MavlinkLink

M = mavlink

# message ids the link can stream, with their default interval: a number (s), a parameter name whose
# value is a rate in Hz, or None (off until requested)
STREAMS: dict[int, Any] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: "TEL_STATUS_HZ",
    M.MAVLINK_MSG_ID_ATTITUDE: "TEL_RATE_HZ",
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "TEL_RATE_HZ",
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: None,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: None,
}
MIN_INTERVAL_S = 1.0 / 200.0  # fastest stream rate: 200 Hz
ONE_SHOT = set(STREAMS) | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL}

# per-tick work bounds (the GIL: the control loop waits at most about one burst)
TICK_MAX_S = 0.010  # the thread wakes at least this often
DECODE_BUDGET_S = 0.0006  # time to spend decoding datagrams in one tick
DECODE_MAX = 32  # datagrams decoded in one tick at most
DECODE_MIN = 4  # datagrams decoded in one tick whatever they cost
FLOOD_DATAGRAMS = 256  # datagrams decoded without the socket running empty before the rest is dropped
DISCARD_BUDGET_S = 0.0003  # then read-and-drop (counted as rate_limited) for at most this long
REST_S = 0.002  # after a tick that hit its budget, sleep this long
PARAMS_PER_TICK = 8  # PARAM_VALUEs of a full list sent in one tick

# what may reach the core from this link: a token bucket, and a bound on outstanding commands
SUBMIT_BURST = 64
SUBMIT_RATE_HZ = 30.0
MAX_OUTSTANDING = 16
COMMAND_TIMEOUT_S = 3.0
TEXT_MIN_GAP_S = 0.5  # the same refusal text at most this often

MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
TIMED_OUT = f"not applied within {COMMAND_TIMEOUT_S:g} s (is the control loop running?)"


@dataclass
class _Waiting:
    pending: Any
    deadline: float
    done: Any  # callable(result, error: str | None)


class GcsLink:
    """The ground-station link of one vehicle; call :meth:`close` to stop its thread and socket."""

    def __init__(self, core, loop, *, url: str, system_id: int, signing_key: bytes | None = None,
                 say=print, component_id: int = AUTOPILOT_COMPONENT_ID, start: bool = True) -> None:
        self.core = core
        self.loop = loop
        self.say = say
        self.system_id = system_id
        self.component_id = component_id
        self.link = MavlinkLink(url, system_id, component_id, signing_key=signing_key)
        self.stats = self.link.stats
        for k in ("rate_limited", "not_for_us", "handler_errors", "stream_errors", "param_unknown",
                  "commands", "commands_refused", "param_sets", "param_sets_refused", "setpoints",
                  "setpoints_refused", "ticks", "ticks_over_5ms", "tick_cpu_max_us", "cpu_ms"):
            self.stats.extra[k] = 0
        self.t0 = time.monotonic()
        self.stop = threading.Event()
        self._overrides: dict[int, float | None] = {}  # msg id -> interval s (None: disabled)
        self._next_due: dict[int, float] = {}
        self._waiting: list[_Waiting] = []
        self._param_queue: list[int] = []  # indices of a PARAM_REQUEST_LIST still to send
        self._changed: set[str] = set()  # parameters changed by anyone since the last tick
        self._changed_lock = threading.Lock()
        self._tokens = float(SUBMIT_BURST)
        self._tokens_t = self.t0
        self._setpoint_next: tuple[float, float] | None = None
        self._setpoint_last: tuple[float, float] | None = None
        self._setpoint_busy = False
        self._texts_sent: dict[str, float] = {}
        self._chunk_id = 0
        self._seen = self._state_now()
        self._errors_said = 0
        self._peer_told = False
        self._backlog = 0  # datagrams decoded since the socket was last found empty
        self._unsubscribe = core.params.subscribe(self._on_param_change)
        self._thread = threading.Thread(target=self._run, name="gcs-mavlink", daemon=True)
        signing = ", signed" if signing_key is not None else ""
        say(f"MAVLink GCS link {url} (system {system_id}, component {component_id}{signing}), "
            f"local {self.link.local_address[0]}:{self.link.local_address[1]}")
        if start:
            self._thread.start()

    # --- life cycle ------------------------------------------------------------------------------
    def close(self) -> None:
        self.stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        try:
            self._unsubscribe()
        except Exception:
            pass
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
                self._count_error("handler_errors", e)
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
            due = min(self._next_due.values(), default=now + TICK_MAX_S)
            timeout = max(0.0, min(TICK_MAX_S, due - now))
            if self._param_queue or self._waiting:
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
        if self._setpoint_next is not None:
            self._submit_setpoint()
        self._param_changes()
        self._send_param_queue()
        self._watch_state()
        self._streams(now)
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
                    self._count_error("handler_errors", e)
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

    def _for_us(self, m) -> bool:
        """Addressed to this vehicle (or to all) and to its autopilot (or to all components); else counted."""
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok = ts in (0, self.system_id) and tc in (0, self.component_id)
        if not ok:
            self.stats.extra["not_for_us"] += 1
        return ok

    def _tell_notices(self) -> None:
        """The start-up warnings (saved parameters set aside) as STATUSTEXT: at start, and again to the
        first ground station heard."""
        for text in getattr(self.core, "notices", ()):
            self.text(M.MAV_SEVERITY_WARNING, text)

    def _handle(self, m) -> None:
        if not self._peer_told:
            self._peer_told = True
            self._tell_notices()
        t = m.get_type()
        h = self._HANDLERS.get(t)
        if h is not None:
            h(self, m)

    def _reply(self, *msgs) -> None:
        for msg in msgs:
            self.link.send_bytes(self.link.pack(msg))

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
        self._reply(*gs.statustext(severity, text, self._chunk_id))

    def _count_error(self, key: str, e: Exception) -> None:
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

    def _submit(self, kind: str, done, /, **args) -> bool:
        """Queue a command in the core; ``done(result, error)`` is called from this thread when applied."""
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
                    w.done(p.result, p.error)
                elif now > w.deadline:
                    w.done(None, TIMED_OUT)
                else:
                    still.append(w)
            except Exception as e:
                self._count_error("handler_errors", e)
        self._waiting = still

    # --- parameters ------------------------------------------------------------------------------
    def _on_param_change(self, name, old, new) -> None:  # in the thread that changed it (the loop's)
        with self._changed_lock:
            self._changed.add(name)

    def _param_msg(self, index: int):
        store = self.core.params
        return gs.param_value(store.by_index(index), index, len(store))

    def _send_param(self, name: str) -> None:
        self._reply(self._param_msg(self.core.params.index_of(name)))

    def _param_changes(self) -> None:
        if not self._changed:
            return
        with self._changed_lock:
            names, self._changed = self._changed, set()
        for name in names:
            self._send_param(name)  # broadcast changes made by anyone (zenoh, CLI, this link)

    def _send_param_queue(self) -> None:
        q = self._param_queue
        for _ in range(min(PARAMS_PER_TICK, len(q))):
            self._reply(self._param_msg(q.pop(0)))

    def _on_param_request_list(self, m) -> None:
        if self._for_us(m):
            self._param_queue = list(range(len(self.core.params)))  # a new request restarts the list

    def _on_param_request_read(self, m) -> None:
        if not self._for_us(m):
            return
        store = self.core.params
        if m.param_index >= 0:
            if m.param_index >= len(store):
                self.stats.extra["param_unknown"] += 1
                return
            self._reply(self._param_msg(m.param_index))
            return
        if m.param_id not in store:
            self.stats.extra["param_unknown"] += 1
            return
        self._send_param(m.param_id)

    def _on_param_set(self, m) -> None:
        if not self._for_us(m):
            return
        name = m.param_id
        store = self.core.params
        if name not in store:
            self.stats.extra["param_unknown"] += 1
            self.text(M.MAV_SEVERITY_WARNING, f"param set refused: unknown parameter {name[:16]!r}",
                      key="param-unknown")
            return
        d = store.definition(name)
        value = gs.from_wire_float(float(m.param_value))
        if d.type == "int" and math.isfinite(value) and value == math.floor(value):
            value = int(value)
        self.stats.extra["param_sets"] += 1

        def done(result, error, name=name):
            if error is not None:
                self.stats.extra["param_sets_refused"] += 1
                self.text(M.MAV_SEVERITY_WARNING, f"{error}", key=f"param-{name}")
            with self._changed_lock:
                self._changed.discard(name)
            self._send_param(name)  # the new value, or the unchanged one when refused

        if not self._submit("param_set", done, name=name, value=value):
            done(None, f"{name}: too many requests on this link, try again")

    # --- commands --------------------------------------------------------------------------------
    def _ack(self, m, command: int, result: int) -> None:
        self._reply(M.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(),
                                                  m.get_srcComponent()))

    def _on_command_long(self, m) -> None:
        if not self._for_us(m):
            return
        self._command(m, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))

    def _on_command_int(self, m) -> None:
        if not self._for_us(m):
            return
        self._command(m, m.command, (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z))

    def _command(self, m, cmd: int, p: tuple) -> None:
        self.stats.extra["commands"] += 1
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self._cmd_arm(m, cmd, p)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(m, cmd, self.set_interval(_int(p[0]), p[1]))
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _int(p[0])
            if not 0 <= mid <= 0xFFFF:
                self.stats.extra["commands_refused"] += 1
                self._ack(m, cmd, M.MAV_RESULT_DENIED)
                return
            self._ack(m, cmd, M.MAV_RESULT_ACCEPTED)
            self._reply(gs.message_interval(mid, self.interval_us(mid)))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = _int(p[0])
            msg = self._one_shot(mid, p[1])
            if msg is None:
                self.stats.extra["commands_refused"] += 1
                self._ack(m, cmd, M.MAV_RESULT_DENIED)
            else:
                self._ack(m, cmd, M.MAV_RESULT_ACCEPTED)
                self._reply(msg)
        elif cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:  # deprecated, still sent by GCSs
            self._ack(m, cmd, M.MAV_RESULT_ACCEPTED)
            self._reply(gs.autopilot_version(self.system_id))
        else:
            self.stats.extra["commands_refused"] += 1
            self._ack(m, cmd, M.MAV_RESULT_UNSUPPORTED)

    def _cmd_arm(self, m, cmd: int, p: tuple) -> None:
        if p[0] not in (0.0, 1.0):
            self.stats.extra["commands_refused"] += 1
            self._ack(m, cmd, M.MAV_RESULT_DENIED)
            self.text(M.MAV_SEVERITY_WARNING, f"arm/disarm: param1 must be 1 (arm) or 0 (disarm): {p[0]!r}",
                      key="cmd-arm-param")
            return
        kind = "arm" if p[0] == 1.0 else "disarm"

        def done(result, error):
            if error is None:
                self._ack(m, cmd, M.MAV_RESULT_ACCEPTED)
                return
            self.stats.extra["commands_refused"] += 1
            if error == TIMED_OUT:
                result = M.MAV_RESULT_FAILED
            elif "no ground truth" in error:  # cannot pass in this run
                result = M.MAV_RESULT_DENIED
            else:  # a pre-arm check that will pass (sensors, GPS, alignment), or too many requests
                result = M.MAV_RESULT_TEMPORARILY_REJECTED
            self._ack(m, cmd, result)
            self.text(M.MAV_SEVERITY_CRITICAL if kind == "arm" else M.MAV_SEVERITY_WARNING,
                      error if error.startswith("arming") else f"{kind} refused: {error}", key=f"cmd-{kind}")

        if not self._submit(kind, done):
            done(None, f"{kind}: too many requests on this link, try again")

    # --- message rates ---------------------------------------------------------------------------
    def default_interval(self, mid: int) -> float | None:
        d = STREAMS.get(mid)
        if isinstance(d, str):
            hz = float(self.core.params.get(d))
            return 1.0 / hz if hz > 0 else None
        return d

    def interval(self, mid: int) -> float | None:
        """The interval of a stream in s (None: off), after SET_MESSAGE_INTERVAL and the minimum."""
        if mid not in STREAMS:
            return None
        v = self._overrides[mid] if mid in self._overrides else self.default_interval(mid)
        return None if v is None else max(MIN_INTERVAL_S, v)

    def interval_us(self, mid: int) -> int:
        """As MESSAGE_INTERVAL reports it: -1 disabled, 0 not available, else the interval in us."""
        if mid not in STREAMS:
            return 0
        v = self.interval(mid)
        return -1 if v is None else int(round(v * 1e6))

    def set_interval(self, mid: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, > 0 is the interval in us."""
        if mid not in STREAMS or not math.isfinite(interval_us):
            self.stats.extra["commands_refused"] += 1
            return M.MAV_RESULT_DENIED
        if interval_us == -1:
            self._overrides[mid] = None
        elif interval_us == 0:
            self._overrides.pop(mid, None)
        elif interval_us > 0:
            self._overrides[mid] = interval_us * 1e-6
        else:
            self.stats.extra["commands_refused"] += 1
            return M.MAV_RESULT_DENIED
        self._next_due.pop(mid, None)
        return M.MAV_RESULT_ACCEPTED

    def _build(self, mid: int):
        core = self.core
        now = time.monotonic()
        t_ms = gs.time_boot_ms(now - self.t0)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return gs.heartbeat(core)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return gs.sys_status(core, self.loop, self.stats)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return gs.attitude(core, t_ms)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return gs.attitude_quaternion(core, t_ms)
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            return gs.servo_output_raw(core, int((now - self.t0) * 1e6))
        if mid == M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            return gs.actuator_output_status(core, int((now - self.t0) * 1e6))
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return gs.attitude_target(core, t_ms)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return gs.autopilot_version(self.system_id)
        return None

    def _one_shot(self, mid: int, param2: float):
        if mid not in ONE_SHOT:
            return None
        if mid == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            asked = _int(param2)
            return gs.message_interval(asked, self.interval_us(asked)) if 0 <= asked <= 0xFFFF else None
        return self._build(mid)

    def _streams(self, now: float) -> None:
        for mid in STREAMS:
            iv = self.interval(mid)
            if iv is None:
                self._next_due.pop(mid, None)
                continue
            due = self._next_due.get(mid)
            if due is None:
                due = now
            if now + 1e-4 < due:
                continue
            try:
                msg = self._build(mid)
                if msg is not None:
                    self._reply(msg)
            except Exception as e:
                self._count_error("stream_errors", e)
            # keep the phase; after a stall start again from now rather than send a burst
            nxt = due + iv
            self._next_due[mid] = nxt if nxt > now else now + iv

    # --- state changes as STATUSTEXT --------------------------------------------------------------
    def _state_now(self) -> tuple:
        c = self.core
        return (bool(c.armed), tuple(c.failsafe.names()), int(c.phase))

    def _watch_state(self) -> None:
        now = self._state_now()
        if now == self._seen:
            return
        armed, fs, phase = now
        was_armed, was_fs, was_phase = self._seen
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

    # --- attitude setpoints ----------------------------------------------------------------------
    def _on_set_attitude_target(self, m) -> None:
        if not self._for_us(m):
            return
        if m.type_mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return  # rates and thrust only: not used by this vehicle
        q = [float(v) for v in m.q]
        n = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else 0.0
        if not 0.5 < n < 1.5:
            self.stats.extra["setpoints_refused"] += 1
            self.text(M.MAV_SEVERITY_WARNING, "SET_ATTITUDE_TARGET refused: q is not a unit quaternion",
                      key="setpoint-q")
            return
        roll, pitch_ned, _ = quat_to_euler(*(v / n for v in q))
        self.stats.extra["setpoints"] += 1
        # the paper's frame (pitch changes sign); 1e-7 rad is below the float32 noise of the quaternion
        self._setpoint_next = (round(roll, 7) + 0.0, round(-pitch_ned, 7) + 0.0)
        self._submit_setpoint()

    def _submit_setpoint(self) -> None:
        """At most one setpoint in flight; a newer one replaces a waiting one; repeats are not resent."""
        if self._setpoint_busy or self._setpoint_next is None:
            return
        sp = self._setpoint_next
        last = self._setpoint_last
        if last is not None and abs(sp[0] - last[0]) < 1e-5 and abs(sp[1] - last[1]) < 1e-5:
            self._setpoint_next = None
            return

        def done(result, error):
            self._setpoint_busy = False
            if error is not None:
                self.stats.extra["setpoints_refused"] += 1
                self.text(M.MAV_SEVERITY_WARNING, error, key="setpoint")
            self._setpoint_next = self._setpoint_next if self._setpoint_next != sp else None
            self._submit_setpoint()

        if self._submit("setpoint", done, roll_rad=sp[0], pitch_rad=sp[1]):
            self._setpoint_busy = True
            self._setpoint_last = sp
        # else: kept in _setpoint_next, tried again with the next setpoint message

    # --- small protocol courtesies ---------------------------------------------------------------
    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self._reply(M.MAVLink_timesync_message(time.monotonic_ns(), m.ts1))

    def _on_mission_request_list(self, m) -> None:
        if self._for_us(m):  # no missions: an empty list, so a GCS does not wait for one
            self._reply(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                        getattr(m, "mission_type", 0)))

    def _on_ftp(self, m) -> None:
        if self._for_us(m):
            msg = gs.ftp_nak(m, m.get_srcSystem(), m.get_srcComponent())
            if msg is not None:
                self._reply(msg)

    _HANDLERS = {
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "TIMESYNC": _on_timesync,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
    }


def _int(x: float) -> int:
    """A command parameter that names a message id or an index (a float on the wire)."""
    if not isinstance(x, (int, float)) or not math.isfinite(x):
        return -1
    return int(x)

