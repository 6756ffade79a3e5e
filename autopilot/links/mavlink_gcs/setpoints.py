"""The attitude setpoints of the MAVLink ground-station link: SET_ATTITUDE_TARGET (its attitude; rates
and thrust are not used by this vehicle) to the core's one command path in the paper's frame. At most one
setpoint is in flight; a newer one replaces a waiting one, and a repeat is not resent. Each one with an
attitude feeds the offboard stream's watch (autopilot/links/mavlink_gcs/modes.py), which flies level through
:meth:`Setpoints.level` when the stream is lost.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from protocols.frames import quat_to_euler

if TYPE_CHECKING:
    from autopilot.links.mavlink_gcs.port import GcsPort

M = mavlink


class Setpoints:
    """The attitude setpoints of one link."""

    def __init__(self, link: GcsPort) -> None:
        self.link = link
        self._next: tuple[float, float] | None = None  # (roll, pitch) rad, waiting to be submitted
        self._last: tuple[float, float] | None = None  # the last one submitted
        self._busy = False

    def handlers(self) -> dict:
        return {"SET_ATTITUDE_TARGET": self._on_set_attitude_target}

    def tick(self) -> None:
        """Submit a waiting setpoint (one that the link's limits held back, or that waited for its turn)."""
        if self._next is not None:
            self._submit()

    def level(self) -> None:
        """Fly level (roll and pitch 0), sent even if the last setpoint of this link was level: another
        ground station may have changed the reference since."""
        self._last = None
        self._next = (0.0, 0.0)
        self._submit()

    def _on_set_attitude_target(self, m) -> None:
        link = self.link
        if not link.for_us(m):
            return
        if m.type_mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return  # rates and thrust only: not used by this vehicle
        q = [float(v) for v in m.q]
        n = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else 0.0
        if not 0.5 < n < 1.5:
            link.stats.extra["setpoints_refused"] += 1
            link.text(M.MAV_SEVERITY_WARNING, "SET_ATTITUDE_TARGET refused: q is not a unit quaternion",
                      key="setpoint-q")
            return
        roll, pitch_ned, _ = quat_to_euler(*(v / n for v in q))
        link.stats.extra["setpoints"] += 1
        link.modes.on_setpoint()
        # the paper's frame (pitch changes sign); 1e-7 rad is below the float32 noise of the quaternion
        self._next = (round(roll, 7) + 0.0, round(-pitch_ned, 7) + 0.0)
        self._submit()

    def _submit(self) -> None:
        """At most one setpoint in flight; a newer one replaces a waiting one; repeats are not resent."""
        if self._busy or self._next is None:
            return
        sp = self._next
        last = self._last
        if last is not None and abs(sp[0] - last[0]) < 1e-5 and abs(sp[1] - last[1]) < 1e-5:
            self._next = None
            return
        link = self.link

        def done(result, error, refusal=None):
            self._busy = False
            if error is not None:
                link.stats.extra["setpoints_refused"] += 1
                link.text(M.MAV_SEVERITY_WARNING, error, key="setpoint")
            self._next = self._next if self._next != sp else None
            self._submit()

        if link.submit("setpoint", done, roll_rad=sp[0], pitch_rad=sp[1]):
            self._busy = True
            self._last = sp
        # else: kept in _next, tried again with the next setpoint message or tick
