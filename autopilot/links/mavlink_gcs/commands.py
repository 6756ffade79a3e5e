"""The command microservice of the MAVLink ground-station link: COMMAND_LONG and COMMAND_INT, each
answered by one COMMAND_ACK. Arm and disarm (param2 = 21196 forces a disarm in the air, except over the unsigned
link of a secure vehicle, ``--mavlink-unsigned``: there it is a plain disarm, refused in flight), land and takeoff
go through the core's one command path and are acknowledged when applied at a step boundary, or refused
with the reason as STATUSTEXT (a disarm in the air: DENIED); MAV_CMD_DO_SET_MODE is answered by the modes
(autopilot/links/mavlink_gcs/modes.py), a takeoff or landing asked as a mode going the way of its command; the
message-interval, home-position and
request-message commands are answered by the streams (autopilot/links/mavlink_gcs/rates.py); anything else is
UNSUPPORTED.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.commands import CommandError
from autopilot.commander.flight import FORCE_DISARM_MAGIC

if TYPE_CHECKING:
    from autopilot.links.mavlink_gcs.port import GcsPort
    from autopilot.links.mavlink_gcs.rates import StreamRates

M = mavlink

#: Why a forced disarm in flight is refused on a secure vehicle whose link runs unsigned (--mavlink-unsigned).
#: (STATUSTEXT carries 50 characters a chunk: "disarm refused: " and the gist fit in the first)
UNSIGNED_FORCE_REFUSED = ("forced disarm needs a signed link: in flight, on a secure vehicle whose MAVLink link runs "
                          "unsigned (--mavlink-unsigned); land first, or force it as operator over zenoh")


class Commands:
    """The commands of one link."""

    def __init__(self, link: GcsPort, streams: StreamRates) -> None:
        self.link = link
        self.streams = streams

    def handlers(self) -> dict:
        return {"COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int}

    def _ack(self, m, command: int, result: int) -> None:
        self.link.reply(M.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(),
                                                      m.get_srcComponent()))

    def _on_command_long(self, m) -> None:
        if not self.link.for_us(m):
            return
        self._command(m, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))

    def _on_command_int(self, m) -> None:
        if not self.link.for_us(m):
            return
        self._command(m, m.command, (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z))

    def _command(self, m, cmd: int, p: tuple) -> None:
        extra = self.link.stats.extra
        extra["commands"] += 1
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self._cmd_arm(m, cmd, p)
        elif cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF):
            self._cmd_nav(m, cmd, p, "land" if cmd == M.MAV_CMD_NAV_LAND else "takeoff")
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            self.link.modes.command(m, p, lambda result: self._ack(m, cmd, result),
                                    lambda reason: self._deny(m, cmd, reason, key=reason[:24]),
                                    lambda kind: self._cmd_nav(m, cmd, (math.nan,) * 7, kind))
        elif not self.streams.command(cmd, p, lambda result: self._ack(m, cmd, result)):
            extra["commands_refused"] += 1
            self._ack(m, cmd, M.MAV_RESULT_UNSUPPORTED)

    def _cmd_arm(self, m, cmd: int, p: tuple) -> None:
        link = self.link
        if p[0] not in (0.0, 1.0):
            link.stats.extra["commands_refused"] += 1
            self._ack(m, cmd, M.MAV_RESULT_DENIED)
            link.text(M.MAV_SEVERITY_WARNING, f"arm/disarm: param1 must be 1 (arm) or 0 (disarm): {p[0]!r}",
                      key="cmd-arm-param")
            return
        kind = "arm" if p[0] == 1.0 else "disarm"
        forced = kind == "disarm" and p[1] == FORCE_DISARM_MAGIC
        # a secure vehicle's link unsigned on request (--mavlink-unsigned): anyone on the network could send it,
        # so a forced disarm is a plain one, refused in flight (on the ground the two are the same)
        unsigned_force = forced and link.secure and not link.signed
        args = {"force": True} if forced and not unsigned_force else {}

        def done(result, error, refusal=None):
            if error is None:
                self._ack(m, cmd, M.MAV_RESULT_ACCEPTED)
                return
            link.stats.extra["commands_refused"] += 1
            if unsigned_force and refusal == CommandError.STATE:
                error = UNSIGNED_FORCE_REFUSED
            if error == link.TIMED_OUT:
                result = M.MAV_RESULT_FAILED
            elif refusal in (CommandError.VALUE, CommandError.STATE):  # not as asked, or not in flight
                result = M.MAV_RESULT_DENIED
            else:  # a pre-arm check that will pass (sensors, GPS, alignment), or too many requests
                result = M.MAV_RESULT_TEMPORARILY_REJECTED
            self._ack(m, cmd, result)
            link.text(M.MAV_SEVERITY_CRITICAL if kind == "arm" else M.MAV_SEVERITY_WARNING,
                      error if error.startswith("arming") else f"{kind} refused: {error}", key=f"cmd-{kind}")

        if not link.submit(kind, done, **args):
            done(None, f"{kind}: too many requests on this link, try again")

    def _cmd_nav(self, m, cmd: int, p: tuple, kind: str) -> None:
        """``land`` where the vehicle is (MAV_CMD_NAV_LAND: its position parameters are not used), ``takeoff``
        to param7, an altitude above mean sea level (NaN: NAV_TKO_HGT above home); answered as ``cmd``."""
        link = self.link
        args = {}
        if kind == "takeoff" and math.isfinite(p[6]):
            home = link.core.status().home
            if home is None:
                self._deny(m, cmd, "takeoff refused: no home position yet (no position fix)")
                return
            args["height_m"] = float(p[6]) - home[2]
            if args["height_m"] <= 0.0:
                self._deny(m, cmd, f"takeoff refused: altitude {p[6]:.2f} m is not above home ({home[2]:.2f} m)")
                return

        def done(result, error, refusal=None):
            if error is None:
                self._ack(m, cmd, M.MAV_RESULT_ACCEPTED)
            elif error == link.TIMED_OUT:
                link.stats.extra["commands_refused"] += 1
                self._ack(m, cmd, M.MAV_RESULT_FAILED)
            else:
                self._deny(m, cmd, error)

        if not link.submit(kind, done, **args):
            done(None, f"{kind}: too many requests on this link, try again")

    def _deny(self, m, cmd: int, reason: str, key: str = "") -> None:
        """DENIED, and the reason as STATUSTEXT (the same command and ``key`` at most every TEXT_MIN_GAP_S)."""
        self.link.stats.extra["commands_refused"] += 1
        self._ack(m, cmd, M.MAV_RESULT_DENIED)
        self.link.text(M.MAV_SEVERITY_WARNING, reason, key=f"cmd-{cmd}-{key}")
