"""The port of the MAVLink ground-station link's rooms: what a room (``rates``, ``params``,
``commands``, ``setpoints``, ``modes``) may use of the shell that composes it
(``autopilot/links/mavlink_gcs/link.py``), and of a sibling room through it.

The rooms type against these Protocols, never against ``GcsLink``: no room imports the link, not even for its
type hints, so the package has no import circle. ``GcsLink`` is what fills the port at run time (a test's
stand-in may fill it as well); a room that needs more of the link adds it here first.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from autopilot.core import Autopilot
    from protocols.mavlink_link import LinkStats


class ModesPort(Protocol):
    """What the other rooms use of the modes room (``modes.Modes``)."""

    offboard: bool

    def command(self, m, p: tuple, ack: Callable[[int], None], deny: Callable[[str], None],
                nav: Callable[[str], None]) -> None: ...

    def on_setpoint(self) -> None: ...


class SetpointsPort(Protocol):
    """What the other rooms use of the setpoints room (``setpoints.Setpoints``)."""

    def level(self) -> None: ...


class GcsPort(Protocol):
    """What the rooms use of the link: answers and texts to the ground station, submissions to the core, the
    link's counters and identity, and the sibling rooms they hand over to."""

    #: the error a submission's ``done`` gets when the loop did not apply it in time
    TIMED_OUT: str
    core: Autopilot  # its status and its parameters are read
    stats: LinkStats  # ``stats.extra`` holds the rooms' counters
    system_id: int
    secure: bool  # a secure vehicle (secure zenoh), whatever this link's signing
    t0: float  # time.monotonic() when the link opened
    modes: ModesPort
    setpoints: SetpointsPort

    @property
    def signed(self) -> bool: ...

    def for_us(self, m) -> bool: ...

    def reply(self, *msgs) -> None: ...

    def text(self, severity: int, text: str, key: str | None = None) -> None: ...

    def submit(self, kind: str, done: Callable[..., None], /, **args) -> bool: ...

    def count_error(self, key: str, e: Exception) -> None: ...
