"""Land detector (not in the paper): on the ground, touching down or in the air, from the vertical speed,
the height above home, the collective thrust and the body rates. A pure law after PX4's multicopter land
detector (``src/modules/land_detector``), adapted to this vehicle. Three stages, each entered once its
condition has held without a break for its hysteresis time, all left at once when a condition fails:

- ground contact: ``|vz| <= vz_max``, height above home ``<= height_max`` (when known), collective thrust at
  most ``contact_thrust_ratio`` of hover (PX4: 30 % of the range from minimum to hover; the minimum is 0 here),
  or any thrust while a descent is commanded (a landing that has hit the ground) or while the vehicle is
  pressed into the ground (below);
- maybe landed: ground contact, thrust at most ``min_thrust_ratio`` of hover (PX4: 10 %), or any thrust while
  pressed, and no roll or pitch rotation, ``hypot(p, q) <= rot_max`` (yaw is left out: this vehicle has no yaw
  control);
- landed: maybe landed, held.

Once maybe landed, the speed and rotation limits are widened by ``widen_when_landed`` (PX4: 2.5) so that
estimator noise on the ground does not end a landing. **Pressed** into the ground: the height hold pushes down
with half its authority or more (``pressed``, from the flight room) and the vehicle, low, does not move. In the
air a push that strong (1.5 m/s^2 or more) is a descent faster than ``vz_max`` within the contact time (with the
default thresholds); standing still under it, the vehicle is held up by the ground, not by its thrust (which the
push leaves at about 70 % of hover), so the thrust is not looked at. A speed or height above the limits, or a
thrust above ``contact_thrust_ratio`` of hover while not pressed (a takeoff), is in the air at once. A disarmed
vehicle, and any vehicle at the first update (PX4 boots landed), takes the stages whose conditions hold at once;
disarmed, thrust and rotation are not looked at. Without ground (``free_fall``: the paper's runs from 1000 m)
there is no ground contact at all: in the air throughout.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

TIME_SLACK_S = 1e-9  #: slack on the hysteresis times (s), so that sampled 0.1 + 0.2 meets a 0.3 s delay


class LandedState(enum.IntEnum):
    """What the detector reports, numbered as MAVLink's MAV_LANDED_STATE."""

    UNDEFINED = 0  # before the first update
    ON_GROUND = 1  # landed
    IN_AIR = 2
    TAKEOFF = 3  # ground contact or maybe landed, coming from landed (thrust rising)
    LANDING = 4  # ground contact or maybe landed, coming from the air (touchdown)


class DetectorState(enum.IntEnum):
    """The detector's own stage, in the order a landing passes through them."""

    IN_AIR, GROUND_CONTACT, MAYBE_LANDED, LANDED = 0, 1, 2, 3


_REPORTED = {None: LandedState.UNDEFINED, DetectorState.LANDED: LandedState.ON_GROUND,
             DetectorState.IN_AIR: LandedState.IN_AIR}


class LandDetectorSettings(NamedTuple):
    """Thresholds of the land detector (defaults: PX4's, with the thrust taken relative to hover).

    Attributes
    ----------
    vz_max_m_s : float
        Largest vertical speed, either way, for ground contact (PX4 ``LNDMC_Z_VEL_MAX``).
    rot_max_rad_s : float
        Largest roll/pitch rate ``hypot(p, q)`` for maybe landed (PX4 ``LNDMC_ROT_MAX``, 20 deg/s).
    contact_thrust_ratio : float
        Collective thrust over hover thrust at or below which ground contact is possible.
    min_thrust_ratio : float
        Collective thrust over hover thrust at or below which maybe landed is possible.
    height_max_m : float
        Height above home at or below which the vehicle may be landed (PX4 ``LNDMC_ALT_GND``, 2 m).
    ground_contact_s, maybe_landed_s, landed_s : float
        Hysteresis time of each stage (s); together PX4's ``LNDMC_TRIG_TIME`` of 1 s.
    disarm_delay_s : float
        Landed this long after a flight: :attr:`LandDetector.disarm_due` (PX4 ``COM_DISARM_LAND``); 0 = never.
    widen_when_landed : float
        Factor on ``vz_max_m_s`` and ``rot_max_rad_s`` once maybe landed (at least 1).
    """

    vz_max_m_s: float = 0.25
    rot_max_rad_s: float = 0.35
    contact_thrust_ratio: float = 0.3
    min_thrust_ratio: float = 0.1
    height_max_m: float = 2.0
    ground_contact_s: float = 0.3
    maybe_landed_s: float = 0.3
    landed_s: float = 0.4
    disarm_delay_s: float = 2.0
    widen_when_landed: float = 2.5


def check_settings(settings: LandDetectorSettings) -> LandDetectorSettings:
    """Return ``settings``, or raise ValueError naming a field that is negative, not finite or out of order."""
    for name, value in settings._asdict().items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
            raise ValueError(f"land detector {name} = {value!r}: must be a finite number >= 0")
    if settings.min_thrust_ratio > settings.contact_thrust_ratio or settings.widen_when_landed < 1.0:
        raise ValueError("land detector: min_thrust_ratio must be <= contact_thrust_ratio, widen_when_landed >= 1")
    return settings


def out_of_reach(s: LandDetectorSettings, free_fall: bool, vz_up_m_s: float, height_m: float | None) -> bool:
    """In the air, no ground contact can be seen: no ground, or moving vertically, or high (the thresholds as
    in the air, unwidened). False for a NaN, which the full checks take."""
    return free_fall or abs(vz_up_m_s) > s.vz_max_m_s or (height_m is not None and height_m > s.height_max_m)


class _Held:
    """True once its condition has held for ``delay_s`` without a break; false at once when it fails."""

    __slots__ = ("delay_s", "since")

    def __init__(self, delay_s: float) -> None:
        self.delay_s, self.since = float(delay_s), None

    def update(self, t_s: float, condition: bool, at_once: bool = False) -> bool:
        if not condition:
            self.since = None
            return False
        if at_once:
            self.since = -math.inf
        elif self.since is None:
            self.since = t_s
        return t_s - self.since >= self.delay_s - TIME_SLACK_S


class LandDetector:
    """Land detector, one call of :meth:`update` per control step; see the module docstring."""

    def __init__(self, settings: LandDetectorSettings | None = None) -> None:
        self.settings = check_settings(settings or LandDetectorSettings())
        self.reset()

    def set_settings(self, settings: LandDetectorSettings) -> None:
        """New thresholds (checked); the stage reached is kept, the hysteresis clocks start again."""
        state, flown = self._state, self._flown
        self.settings = check_settings(settings)
        self.reset()
        self._state, self._flown = state, flown
        if state in (DetectorState.LANDED, DetectorState.IN_AIR):
            self._from = state

    def reset(self) -> None:
        """Forget everything: the next update is taken as the first (stages that hold are taken at once)."""
        s = self.settings
        self._contact, self._maybe = _Held(s.ground_contact_s), _Held(s.maybe_landed_s)
        self._landed, self._disarm = _Held(s.landed_s), _Held(s.disarm_delay_s)
        self._state: DetectorState | None = None
        self._from = DetectorState.LANDED  # the last of LANDED / IN_AIR (PX4 boots landed)
        self._flown = False  # in the air since arming
        self._disarm_due = False

    def update(self, t_s: float, *, armed: bool, vz_up_m_s: float, height_m: float | None,
               thrust_ratio: float, rates_rad_s: tuple[float, float, float], free_fall: bool,
               descending: bool = False, pressed: bool = False) -> LandedState:
        """Take one step and return the MAVLink landed state.

        Parameters
        ----------
        t_s : float
            Time of the step (s), any origin, not decreasing.
        armed : bool
            Whether the vehicle is armed.
        vz_up_m_s : float
            Vertical speed, positive up (m/s).
        height_m : float or None
            Height above home, up (m); None when not known (the height check is skipped).
        thrust_ratio : float
            Collective thrust over hover thrust, e.g. ``sum(omega_i^2) / (3 omega_t^2)``.
        rates_rad_s : tuple of float
            Body rates ``(p, q, r)`` (rad/s), either the paper's frame or FRD (only ``hypot(p, q)`` is used).
        free_fall : bool
            The scenario has no ground: ground contact is never reported.
        descending : bool
            A descent is commanded (landing): when the vehicle is low and not moving, that is ground
            contact whatever the thrust (PX4's "hit ground"), so that the landing can cut the thrust.
        pressed : bool
            The height hold pushes down with half its authority or more: low and not moving, that is ground
            contact and maybe landed whatever the thrust (a vehicle pressed into the ground is landed).

        Returns
        -------
        LandedState
            See also :attr:`state`. A non-finite input fails its check (in the air).
        """
        s = self.settings
        if armed and self._state is DetectorState.IN_AIR and out_of_reach(s, free_fall, vz_up_m_s, height_m):
            # in the air and out of the ground's reach: every check fails, as the full path below would find, and
            # the state stays IN_AIR (what most steps of a flight see, for three comparisons)
            self._contact.since = self._maybe.since = self._landed.since = self._disarm.since = None
            self._from, self._flown, self._disarm_due = DetectorState.IN_AIR, True, False
            return LandedState.IN_AIR
        at_once = self._state is None or not armed
        widen = s.widen_when_landed if (self._state or 0) >= DetectorState.MAYBE_LANDED else 1.0
        still = abs(vz_up_m_s) <= s.vz_max_m_s * widen
        low = height_m is None or height_m <= s.height_max_m
        can_touch = still and low and not free_fall
        if armed:
            steady = math.hypot(rates_rad_s[0], rates_rad_s[1]) <= s.rot_max_rad_s * widen
            contact = self._contact.update(
                t_s, can_touch and (descending or pressed or thrust_ratio <= s.contact_thrust_ratio), at_once)
            maybe = self._maybe.update(t_s, contact and steady and (pressed or thrust_ratio <= s.min_thrust_ratio),
                                       at_once)
        else:
            contact = self._contact.update(t_s, can_touch, True)
            maybe = self._maybe.update(t_s, contact, True)
        landed = self._landed.update(t_s, maybe, at_once)
        state = (DetectorState.LANDED if landed else DetectorState.MAYBE_LANDED if maybe
                 else DetectorState.GROUND_CONTACT if contact else DetectorState.IN_AIR)
        if state in (DetectorState.LANDED, DetectorState.IN_AIR):
            self._from = state
        self._flown = armed and (self._flown or state == DetectorState.IN_AIR)
        self._disarm_due = self._disarm.update(t_s, landed and self._flown and s.disarm_delay_s > 0.0)
        self._state = state
        return self.landed_state

    @property
    def state(self) -> DetectorState | None:
        """The detector's own stage after the last update (None before the first)."""
        return self._state

    @property
    def landed_state(self) -> LandedState:
        """The MAVLink landed state after the last update (UNDEFINED before the first)."""
        if self._state in (None, DetectorState.LANDED, DetectorState.IN_AIR):
            return _REPORTED[self._state]
        return LandedState.TAKEOFF if self._from == DetectorState.LANDED else LandedState.LANDING

    @property
    def flown(self) -> bool:
        """In the air at some step since arming."""
        return self._flown

    @property
    def disarm_due(self) -> bool:
        """Armed and landed, after having been in the air, for ``disarm_delay_s``: time to disarm."""
        return self._disarm_due
