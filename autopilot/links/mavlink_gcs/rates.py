"""Heartbeat and streams of the MAVLink ground-station link: which messages are streamed and how often
(their defaults, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL), the one-shot requests (REQUEST_MESSAGE and
the older REQUEST_AUTOPILOT_CAPABILITIES), and the scheduler that sends what is due on each tick.

The messages are built by streams.py (status, attitude, outputs) and position.py
(position, home, landed state) from the core's status and its latest record. HOME_POSITION is also sent
whenever home changes, and answers MAV_CMD_GET_HOME_POSITION.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.links.mavlink_gcs import position as gp
from autopilot.links.mavlink_gcs import streams as gs

if TYPE_CHECKING:
    from autopilot.links.mavlink_gcs.port import GcsPort

M = mavlink

# message ids the link can stream, with their default interval: a number (s), a parameter name whose
# value is a rate in Hz, or None (off until requested)
STREAMS: dict[int, Any] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: "TEL_STATUS_HZ",
    M.MAVLINK_MSG_ID_BATTERY_STATUS: "TEL_STATUS_HZ",  # once the pack has reported
    M.MAVLINK_MSG_ID_ATTITUDE: "TEL_RATE_HZ",
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "TEL_RATE_HZ",
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: None,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: None,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: "TEL_STATUS_HZ",
    M.MAVLINK_MSG_ID_HOME_POSITION: None,  # sent when home changes, and on request
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "TEL_STATUS_HZ",
    M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    M.MAVLINK_MSG_ID_ALTITUDE: 0.25,
}
MIN_INTERVAL_S = 1.0 / 200.0  # fastest stream rate: 200 Hz
ONE_SHOT = set(STREAMS) | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL}

MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520


class StreamRates:
    """The streams of one link: their intervals, the one-shot requests, and what is due when."""

    def __init__(self, core, loop, link: GcsPort) -> None:
        self.core = core
        self.loop = loop
        self.link = link
        self._overrides: dict[int, float | None] = {}  # msg id -> interval s (None: disabled)
        self._next_due: dict[int, float] = {}
        self._home_sent: tuple | None = None  # the home last sent as HOME_POSITION

    def next_due(self) -> float | None:
        """When the next stream is due (time.monotonic()), or None before the first tick and when all are off."""
        return min(self._next_due.values(), default=None)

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
            self.link.stats.extra["commands_refused"] += 1
            return M.MAV_RESULT_DENIED
        if interval_us == -1:
            self._overrides[mid] = None
        elif interval_us == 0:
            self._overrides.pop(mid, None)
        elif interval_us > 0:
            self._overrides[mid] = interval_us * 1e-6
        else:
            self.link.stats.extra["commands_refused"] += 1
            return M.MAV_RESULT_DENIED
        self._next_due.pop(mid, None)
        return M.MAV_RESULT_ACCEPTED

    # --- the commands of this microservice -------------------------------------------------------
    def command(self, cmd: int, p: tuple, ack) -> bool:
        """Answer a command of this microservice: ``ack(result)``, then the requested message if any.
        False when ``cmd`` is not one of them (nothing is sent)."""
        link = self.link
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ack(self.set_interval(_int(p[0]), p[1]))
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _int(p[0])
            if not 0 <= mid <= 0xFFFF:
                link.stats.extra["commands_refused"] += 1
                ack(M.MAV_RESULT_DENIED)
                return True
            ack(M.MAV_RESULT_ACCEPTED)
            link.reply(gs.message_interval(mid, self.interval_us(mid)))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = _int(p[0])
            msg = self._one_shot(mid, p[1])
            if msg is None:
                link.stats.extra["commands_refused"] += 1
                ack(M.MAV_RESULT_DENIED)
            else:
                ack(M.MAV_RESULT_ACCEPTED)
                link.reply(msg)
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:  # deprecated for REQUEST_MESSAGE, still sent by GCSs
            msg = self._build(M.MAVLINK_MSG_ID_HOME_POSITION)
            if msg is None:
                link.stats.extra["commands_refused"] += 1
                ack(M.MAV_RESULT_TEMPORARILY_REJECTED)
                link.text(M.MAV_SEVERITY_INFO, "no home position yet (no position fix)", key="no-home")
            else:
                ack(M.MAV_RESULT_ACCEPTED)
                link.reply(msg)
        elif cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:  # deprecated, still sent by GCSs
            ack(M.MAV_RESULT_ACCEPTED)
            link.reply(gs.autopilot_version(link.system_id))
        else:
            return False
        return True

    # --- building and sending --------------------------------------------------------------------
    def _build(self, mid: int):
        t0 = self.link.t0
        now = time.monotonic()
        t_ms = gs.time_boot_ms(now - t0)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return gs.heartbeat(self.core.status(), self.link.modes.offboard)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return gs.sys_status(self.core.status(), self.loop, self.link.stats)
        rec = self.core.latest
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return gs.battery_status(rec.battery)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return gs.attitude(rec, t_ms)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return gs.attitude_quaternion(rec, t_ms)
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            return gs.servo_output_raw(rec, int((now - t0) * 1e6))
        if mid == M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            return gs.actuator_output_status(rec, int((now - t0) * 1e6))
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return gs.attitude_target(rec, t_ms)
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return gp.global_position_int(rec, t_ms)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return gp.local_position_ned(rec, t_ms)
        if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            return gp.gps_raw_int(rec)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return gp.home_position(rec.home, rec.time_usec)
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return gp.extended_sys_state(rec)
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            return gp.vfr_hud(rec, self.core.status().trim_rad_s)
        if mid == M.MAVLINK_MSG_ID_ALTITUDE:
            return gp.altitude(rec, rec.time_usec)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return gs.autopilot_version(self.link.system_id)
        return None

    def _one_shot(self, mid: int, param2: float):
        if mid not in ONE_SHOT:
            return None
        if mid == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            asked = _int(param2)
            return gs.message_interval(asked, self.interval_us(asked)) if 0 <= asked <= 0xFFFF else None
        return self._build(mid)

    def tick(self, now: float) -> None:
        """Send every stream that is due, and HOME_POSITION when home has changed."""
        home = self.core.latest.home
        if home is not None and home != self._home_sent:
            self._home_sent = home
            try:
                self.link.reply(self._build(M.MAVLINK_MSG_ID_HOME_POSITION))
            except Exception as e:
                self.link.count_error("stream_errors", e)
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
                    self.link.reply(msg)
            except Exception as e:
                self.link.count_error("stream_errors", e)
            # keep the phase; after a stall start again from now rather than send a burst
            nxt = due + iv
            self._next_due[mid] = nxt if nxt > now else now + iv


def _int(x: float) -> int:
    """A command parameter that names a message id or an index (a float on the wire)."""
    if not isinstance(x, (int, float)) or not math.isfinite(x):
        return -1
    return int(x)
