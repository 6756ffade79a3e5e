"""The modes of the MAVLink ground-station link: the HEARTBEAT's custom_mode, MAV_CMD_DO_SET_MODE, and
offboard attitude with its loss timeout (``COM_OF_LOSS_T``).

The encoding is PX4's custom-mode layout (main mode in bits 16-23, sub mode in bits 24-31), with the modes
that are true of this vehicle. The reason is MAVSDK: it decodes the custom_mode of every autopilot that is
not ArduPilot (MAV_AUTOPILOT_GENERIC included) with PX4's table, and its offboard plugin stops streaming
setpoints 3 s after ``offboard.start()`` unless a HEARTBEAT decodes to OFFBOARD; it also sends PX4's numbers
in MAV_CMD_DO_SET_MODE (param2 main mode, param3 sub mode). Every value of this layout is at least 65536, so
MAVProxy, which names a generic tricopter's custom_mode after ArduCopter's small numbers, shows it as a
plain number and never as an ArduCopter mode. Bits 8-15 carry the simulator's phase (reserved in PX4's
layout, ignored by MAVSDK); bits 0-7 are 0.

Offboard is this link's state: entered by DO_SET_MODE OFFBOARD while armed in the air with a
SET_ATTITUDE_TARGET stream already coming (as PX4 requires), left by DO_SET_MODE to the hold mode (what
MAVSDK's ``offboard.stop()`` sends: AUTO/LOITER), by a takeoff, landing or disarm, or when no setpoint came
for ``COM_OF_LOSS_T``: then the vehicle flies level, through the core's command path as any setpoint.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from protocols.kinds import FlightMode

if TYPE_CHECKING:
    from autopilot.links.mavlink_gcs.port import GcsPort

M = mavlink

# PX4's main modes (px4_custom_mode.h) and the sub modes of AUTO this vehicle has
MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD, MAIN_STABILIZED = 2, 3, 4, 6, 7
SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_LAND = 2, 3, 6
MAIN_NAMES = {MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL", MAIN_AUTO: "AUTO", MAIN_OFFBOARD: "OFFBOARD",
              MAIN_STABILIZED: "STABILIZED"}
ACCEPTED_MODES = ("OFFBOARD (6)", "AUTO (4) with LOITER (3): leave offboard, level", "AUTO (4) with LAND (6)",
                  "AUTO (4) with TAKEOFF (2)", "the hold mode in force (ALTCTL 2, POSCTL 3 or STABILIZED 7)")


def hold_main_mode(height_hold: bool, velocity_hold: bool) -> int:
    """What the operator's setpoints fly, in PX4's words: the velocity hold is POSCTL, the height hold alone
    ALTCTL, the attitude alone STABILIZED."""
    if velocity_hold:
        return MAIN_POSCTL
    return MAIN_ALTCTL if height_hold else MAIN_STABILIZED


def px4_mode(flight_mode: str, offboard: bool, height_hold: bool, velocity_hold: bool) -> tuple[int, int]:
    """(main, sub) mode of the vehicle's state."""
    if flight_mode == FlightMode.TAKEOFF:
        return MAIN_AUTO, SUB_AUTO_TAKEOFF
    if flight_mode == FlightMode.LAND:
        return MAIN_AUTO, SUB_AUTO_LAND
    if offboard:
        return MAIN_OFFBOARD, 0
    return hold_main_mode(height_hold, velocity_hold), 0


def custom_mode(st, offboard: bool = False) -> int:
    """HEARTBEAT.custom_mode of a :class:`~autopilot.record.CoreStatus`: PX4's layout, the phase in bits 8-15."""
    main, sub = px4_mode(st.flight_mode, offboard, st.height_hold, st.velocity_hold)
    return (sub << 24) | (main << 16) | ((int(st.phase) & 0xFF) << 8)


def _byte(x) -> int:
    """A DO_SET_MODE parameter that names a mode number (a float on the wire); -1 when it cannot."""
    if not isinstance(x, (int, float)) or not math.isfinite(x) or x != int(x) or not 0 <= x <= 255:
        return -1
    return int(x)


class Modes:
    """DO_SET_MODE and the offboard state of one link."""

    def __init__(self, link: GcsPort) -> None:
        self.link = link
        self.offboard = False
        self.last_setpoint: float | None = None  # time.monotonic() of the last SET_ATTITUDE_TARGET

    def loss_timeout_s(self) -> float:
        return float(self.link.core.params.get("COM_OF_LOSS_T"))

    def on_setpoint(self) -> None:
        """A SET_ATTITUDE_TARGET with an attitude arrived (counts for the offboard stream)."""
        self.last_setpoint = time.monotonic()

    def tick(self, now: float | None = None) -> None:
        """Leave offboard when its stream is lost (and fly level), or when the vehicle no longer flies it."""
        if not self.offboard:
            return
        now = time.monotonic() if now is None else now
        st = self.link.core.status()
        if not st.armed or st.flight_mode != FlightMode.HOLD:
            self.offboard = False
            self.link.text(M.MAV_SEVERITY_INFO, "offboard ended: "
                           + ("disarmed" if not st.armed else f"flight mode {st.flight_mode}"))
            return
        limit = self.loss_timeout_s()
        if self.last_setpoint is None or now - self.last_setpoint > limit:
            self.offboard = False
            self.link.setpoints.level()
            self.link.text(M.MAV_SEVERITY_WARNING,
                           f"offboard lost: no SET_ATTITUDE_TARGET for {limit:g} s (COM_OF_LOSS_T); flying level")

    def command(self, m, p: tuple, ack, deny, nav) -> None:
        """MAV_CMD_DO_SET_MODE: param1 base mode (CUSTOM_MODE_ENABLED set), param2 main mode, param3 sub mode.
        ``ack(result)``, ``deny(reason)``, ``nav(kind)`` (a takeoff or landing, answered by the commands)."""
        base, main, sub = _byte(p[0]), _byte(p[1]), _byte(p[2])
        if base < 0 or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            deny(f"set mode refused: param1 {p[0]!r} must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) set; "
                 f"modes are PX4's custom main/sub modes in param2/param3")
            return
        st = self.link.core.status()
        hold = hold_main_mode(st.height_hold, st.velocity_hold)
        if main == MAIN_OFFBOARD:
            refusal = self._offboard_refusal(st)
            if refusal:
                deny(f"offboard refused: {refusal}")
                return
            if not self.offboard:
                self.offboard = True
                self.link.text(M.MAV_SEVERITY_INFO, "offboard: following SET_ATTITUDE_TARGET")
            ack(M.MAV_RESULT_ACCEPTED)
        elif main == MAIN_AUTO and sub == SUB_AUTO_LAND:
            nav("land")
        elif main == MAIN_AUTO and sub == SUB_AUTO_TAKEOFF:
            nav("takeoff")
        elif (main == MAIN_AUTO and sub == SUB_AUTO_LOITER) or (main == hold and sub == 0):
            if self.offboard:
                self.offboard = False
                self.link.setpoints.level()
                self.link.text(M.MAV_SEVERITY_INFO, "offboard ended by the ground station; flying level")
            ack(M.MAV_RESULT_ACCEPTED)
        else:
            name = MAIN_NAMES.get(main, str(main))
            deny(f"set mode refused: main mode {name} sub mode {sub} is not a mode of this vehicle; accepted: "
                 + "; ".join(ACCEPTED_MODES))

    def _offboard_refusal(self, st) -> str | None:
        if not st.armed:
            return "not armed"
        if st.flight_mode != FlightMode.HOLD:
            return f"flight mode {st.flight_mode} (offboard needs the vehicle in the air, holding)"
        limit = self.loss_timeout_s()
        if self.last_setpoint is None or time.monotonic() - self.last_setpoint > limit:
            return f"no SET_ATTITUDE_TARGET within COM_OF_LOSS_T = {limit:g} s (stream setpoints first)"
        return None
