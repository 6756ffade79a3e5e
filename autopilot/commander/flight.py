"""Flight state (not in the paper): home, the land detector, what the vehicle is doing, and the disarm rule.

- **Home** is the origin of the autopilot's local frame (north, east, down). A runner gives the ground under
  the simulator's start point (``--home``, from the scenario), so a vehicle held at 10 m reads 10 m; without
  it, home is the first position fix (a vehicle started on the ground, as a real one is).
- **The land detector** (``land_detector.py``) runs every step on the estimate and on the last rotor command.
- **The flight mode** (:class:`~protocols.kinds.FlightMode`): ``hold`` flies the operator's setpoints;
  ``takeoff`` climbs from the ground to a height at ``NAV_TKO_SPEED``; ``land`` descends at
  ``NAV_LAND_SPEED``, level, and once the detector sees ground contact cuts the thrust over
  ``NAV_CUT_TIME``; ``idle`` is armed on the ground with the rotors stopped. Arming on the ground idles;
  landed and idle for ``COM_DISARM_LAND`` after a flight, or for ``COM_DISARM_PRFLT`` after arming without a
  takeoff (PX4's pre-flight disarm), the vehicle disarms. A vehicle in ``hold`` that the height hold presses
  into the ground (pushing down with half its authority or more, :attr:`FlightSettings.press_v_z`, while it does
  not move) is landed for the detector; it then idles and disarms as after a landing.
- **Disarming**: a plain disarm is refused unless the detector says landed (or knows nothing yet, before the
  first sample); a forced one (``--force``, MAVLink param2 = 21196) always disarms.

Takeoff and landing move the height reference; they need the height hold (``HGT_HOLD_EN = 1``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from autopilot.commander.land_detector import DetectorState, LandDetector, LandDetectorSettings, LandedState
from autopilot.messages import FlightStep
from autopilot.record import when
from protocols.geo import ne_from_geodetic
from protocols.kinds import FlightMode

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4's and ArduPilot's magic number).
FORCE_DISARM_MAGIC = 21196
#: Within this of the takeoff height (m), the takeoff is done and the vehicle holds.
TAKEOFF_DONE_M = 0.1

DISARM_REFUSED = "in flight; land first (vtav gcs land) or --force"


def thrust_ratio(cmd: tuple[float, float, float], trim: tuple[float, float, float]) -> float:
    """Collective thrust of rotor commands over hover thrust: ``sum(max(w, 0)^2) / sum(trim^2)`` (written out:
    a step's call; the same sums in the same order as ``sum()`` makes them)."""
    a, b, c = cmd
    a, b, c = (0.0 if 0.0 > a else a), (0.0 if 0.0 > b else b), (0.0 if 0.0 > c else c)  # max(w, 0), NaN kept
    t0, t1, t2 = trim
    hover = t0 * t0 + t1 * t1 + t2 * t2
    return (a ** 2 + b ** 2 + c ** 2) / (1e-9 if 1e-9 > hover else hover)


#: The flight stage's decision on a step where nothing of it applies (disarmed, or flying in hold): made once
_FLYING = FlightStep(None, False, 1.0, False)


class FlightSettings(NamedTuple):
    """The navigation parameters (``NAV_*``), the detector's thresholds (``LND_*``, ``COM_DISARM_LAND``) and
    the pre-flight disarm (``COM_DISARM_PRFLT``; 0: never)."""

    detector: LandDetectorSettings
    land_speed_m_s: float = 0.7
    takeoff_speed_m_s: float = 1.5
    takeoff_height_m: float = 2.5
    cut_time_s: float = 0.5
    preflight_disarm_s: float = 10.0
    #: the height hold's ``v_z`` (the mixer's units) at or below which it pushes down with half its authority or
    #: more: pressing the vehicle into the ground when it does not move (None: no height hold)
    press_v_z: float | None = None


class OperatorReferences:
    """The operator's references, paper's frame: roll and pitch (rad), and the height above home (m; None until
    the height hold has one). Set by the setpoint command and by takeoffs and landings; the outer loops read
    them."""

    __slots__ = ("roll", "pitch", "height_m")

    def __init__(self, roll: float = 0.0, pitch: float = 0.0, height_m: float | None = None) -> None:
        self.roll, self.pitch, self.height_m = roll, pitch, height_m


class Flight:
    """Home, the land detector, the flight mode and the operator's references of one vehicle.

    Parameters
    ----------
    settings : FlightSettings
    home : (lat_deg, lon_deg, alt_m) or None
        The ground under the start point; None: the first fix.
    ground : bool
        False for the paper's runs without ground: never landed.
    """

    def __init__(self, settings: FlightSettings, home: tuple[float, float, float] | None = None,
                 ground: bool = True, say=print) -> None:
        self.settings = settings
        self.home = tuple(home) if home is not None else None
        self.ground = ground
        self.say = say
        self.detector = LandDetector(settings.detector)
        self.mode = FlightMode.HOLD
        self._ref: float | None = None  # the moving height reference of a takeoff or landing
        self._target: float | None = None
        self._scale = 1.0
        self._ceiling = 1.0  # the largest rotor scale of a landing (below 1: a failsafe's blind descent)
        self.resting = False  # landed with the rotors stopped after the last step (:meth:`track_rest`)
        self._idle_since: float | None = None  # when the rotors went to idle (armed on the ground)
        self.disarm_reason = ""  # why the last automatic disarm
        self.refs = OperatorReferences()

    def configure(self, settings: FlightSettings) -> None:
        """New parameter values; the detector keeps its stage when its thresholds are unchanged."""
        if settings.detector != self.settings.detector:
            self.detector.set_settings(settings.detector)
        self.settings = settings

    # --- home and the local frame ---------------------------------------------------------------------
    def local_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """A position fix in the local frame (m, NED from home); the first fix is home if none was given."""
        if self.home is None:
            self.home = (lat_deg, lon_deg, alt_m)
            self.say(f"home set at the first fix: {lat_deg:.7f}, {lon_deg:.7f}, {alt_m:.2f} m")
        lat0, lon0, alt0 = self.home
        n, e = ne_from_geodetic(lat0, lon0, lat_deg, lon_deg)
        return n, e, -(alt_m - alt0)

    # --- what the detector says -----------------------------------------------------------------------
    @property
    def landed_state(self) -> LandedState:
        return self.detector.landed_state

    @property
    def landed(self) -> bool:
        return self.detector.state == DetectorState.LANDED

    def at_rest(self, cmd: tuple[float, float, float]) -> bool:
        """Landed with the rotors stopped (disarmed, or idle on the ground): the vehicle stands still, and the
        estimator may take that as a measurement (zero velocity and rate, gravity), as PX4's EKF2 does at rest."""
        return self.landed and cmd[0] == 0.0 and cmd[1] == 0.0 and cmd[2] == 0.0

    def track_rest(self, cmd: tuple[float, float, float]) -> bool | None:
        """:meth:`at_rest` after this step's command, kept as :attr:`resting`; returned when it changed."""
        rest = self.at_rest(cmd)
        if rest == self.resting:
            return None
        self.resting = rest
        return rest

    def disarm_refusal(self, force: bool) -> str | None:
        """Why a disarm of an armed vehicle is refused now (None: it may go ahead; a forced one in the air
        is said)."""
        if self.detector.state is None or self.landed:
            return None
        if force:
            self.say("forced disarm in the air: the rotors stop")
            return None
        return DISARM_REFUSED

    # --- commands -------------------------------------------------------------------------------------
    def on_armed(self, held: bool = False) -> None:
        """Arming on the ground idles the rotors; in the air it holds. A vehicle the simulator holds (its
        hold phase) always holds: held still and low, the detector cannot tell a stand from the ground, and
        idling a vehicle that is released in the air would drop it."""
        self.mode = FlightMode.IDLE if self.landed and not held else FlightMode.HOLD
        self._scale = 0.0 if self.mode == FlightMode.IDLE else 1.0
        self._idle_since = None  # (the first idle step)

    def on_disarmed(self) -> None:
        self.mode = FlightMode.HOLD
        self._ref = self._target = None
        self._scale = self._ceiling = 1.0

    def takeoff(self, height_m: float | None, *, armed: bool, height_hold: bool, height_now: float) -> str | None:
        """Start a takeoff to ``height_m`` above home (None: ``NAV_TKO_HGT``); the refusal, or None."""
        target = self.settings.takeoff_height_m if height_m is None else float(height_m)
        if not math.isfinite(target) or target <= 0.0:
            return f"takeoff height {height_m!r} is not accepted; accepted: a height above home > 0 m"
        if not armed:
            return "takeoff refused: not armed (vtav gcs arm first)"
        if not height_hold:
            return "takeoff refused: the height hold is off (set HGT_HOLD_EN = 1)"
        if self.mode != FlightMode.IDLE:
            return "takeoff refused: already in the air (change the height with vtav gcs setpoint --height-m)"
        self.mode = FlightMode.TAKEOFF
        self._ref, self._target, self._scale, self._ceiling = height_now, target, 1.0, 1.0
        self.say(f"takeoff to {target:g} m")
        return None

    def land(self, *, armed: bool, height_hold: bool, height_now: float, ref_height_m: float | None) -> str | None:
        """Start a landing from where the vehicle is; the refusal, or None."""
        if not armed:
            return "land refused: not armed"
        if not height_hold:
            return "land refused: the height hold is off (set HGT_HOLD_EN = 1)"
        if self.mode in (FlightMode.IDLE, FlightMode.LAND):
            return None  # on the ground already, or landing
        self.mode = FlightMode.LAND
        self._ref = min(height_now, ref_height_m if ref_height_m is not None else height_now)
        self._target, self._ceiling = None, 1.0
        self.say(f"landing from {height_now:.2f} m")
        return None

    def failsafe_land(self, *, height_hold: bool, height_now: float, ref_height_m: float | None,
                      descent_scale: float) -> None:
        """A failsafe's landing (``FS_ACTION`` = land): level, and down. With the height hold, the ordinary
        landing; without it (nothing measures the descent), the rotors at ``descent_scale`` of the law's
        speeds until ground contact, then cut as in a landing. Nothing changes on the ground or landing."""
        if self.mode in (FlightMode.IDLE, FlightMode.LAND):
            return
        if height_hold:
            self.land(armed=True, height_hold=True, height_now=height_now, ref_height_m=ref_height_m)
            return
        self.mode, self._ref, self._target = FlightMode.LAND, height_now, None
        self._scale = self._ceiling = descent_scale
        self.say(f"failsafe landing from {height_now:.2f} m without the height hold: rotors at "
                 f"{descent_scale:.3f} of the law's speeds until ground contact")

    def command(self, kind: str, height_m: float | None, *, armed: bool, height_hold: bool, height_now: float,
                ref_height_m: float | None) -> str | None:
        """``land`` or ``takeoff`` (to ``height_m``); the refusal, or None."""
        if kind == "land":
            return self.land(armed=armed, height_hold=height_hold, height_now=height_now, ref_height_m=ref_height_m)
        return self.takeoff(height_m, armed=armed, height_hold=height_hold, height_now=height_now)

    def hold(self) -> None:
        """An operator's height setpoint ends a takeoff or a landing in the air."""
        if self.mode in (FlightMode.TAKEOFF, FlightMode.LAND):
            self.mode = FlightMode.HOLD
            self._ref = self._target = None
            self._scale = self._ceiling = 1.0

    # --- each step ------------------------------------------------------------------------------------
    def step(self, t_s: float, dt: float, settings: FlightSettings, trim: tuple, *, armed: bool, height_m: float,
             vz_up_m_s: float, rates: tuple[float, float, float], last_cmd: tuple, v_z: float = 0.0) -> FlightStep:
        """One step of the core: the settings in force (``trim``: the hover speeds, for the thrust ratio of
        ``last_cmd``; ``v_z``: the last step's vertical command, whether the height hold presses down), then
        :meth:`update`; an automatic disarm is announced here, done by the core."""
        if settings is not self.settings:
            self.configure(settings)
        press = settings.press_v_z
        nav = self.update(t_s, dt, armed=armed, height_m=height_m, vz_up_m_s=vz_up_m_s,
                          thrust_ratio=thrust_ratio(last_cmd, trim), rates=rates,
                          pressed=press is not None and v_z <= press)
        if nav.disarm:
            self.say(f"{when(t_s)} disarmed: {self.disarm_reason}")
        return nav

    def update(self, t_s: float, dt: float, *, armed: bool, height_m: float, vz_up_m_s: float,
               thrust_ratio: float, rates: tuple[float, float, float], pressed: bool = False) -> FlightStep:
        """Run the detector on this step's estimate and the last command, then the flight mode. ``pressed``: the
        height hold pushes down with half its authority or more (looked at in ``hold`` only)."""
        s = self.settings
        mode = self.mode
        pressed = pressed and armed and mode == FlightMode.HOLD
        self.detector.update(t_s, armed=armed, vz_up_m_s=vz_up_m_s, height_m=height_m, thrust_ratio=thrust_ratio,
                             rates_rad_s=rates, free_fall=not self.ground,
                             descending=mode == FlightMode.LAND, pressed=pressed)
        state = self.detector.state
        if not armed:
            return _FLYING
        if pressed and self.landed:  # pressed into the ground in hold: landed, as after a landing
            self.mode, self._scale, self._idle_since = FlightMode.IDLE, 0.0, None
            self.say(f"pressed into the ground at {height_m:.2f} m: landed, rotors at idle")
            return FlightStep(None, True, 0.0, False)
        if mode == FlightMode.TAKEOFF:
            self._ref = min(self._target, self._ref + s.takeoff_speed_m_s * dt)
            if self._ref >= self._target and abs(height_m - self._target) <= TAKEOFF_DONE_M:
                self.mode = FlightMode.HOLD
                self.say(f"takeoff done at {height_m:.2f} m")
                return FlightStep(self._target, False, 1.0, False)
            return FlightStep(self._ref, False, 1.0, False)
        if mode == FlightMode.LAND:
            self._ref -= s.land_speed_m_s * dt
            touching = state is not None and state >= DetectorState.GROUND_CONTACT
            rate = dt / s.cut_time_s if s.cut_time_s > 0 else 1.0
            self._scale = max(0.0, self._scale - rate) if touching else min(self._ceiling, self._scale + rate)
            if self.landed and self._scale == 0.0:
                self.mode = FlightMode.IDLE
                self.say("landed: rotors at idle")
            return FlightStep(self._ref, True, self._scale, False)
        if mode == FlightMode.IDLE:
            if self._idle_since is None:
                self._idle_since = t_s
            d = self.detector
            early = (not d.flown and s.preflight_disarm_s > 0.0
                     and t_s - self._idle_since >= s.preflight_disarm_s)
            if early:
                self.disarm_reason = f"no takeoff within COM_DISARM_PRFLT = {s.preflight_disarm_s:g} s of arming"
            elif d.disarm_due:
                self.disarm_reason = f"landed for COM_DISARM_LAND = {s.detector.disarm_delay_s:g} s"
            return FlightStep(None, True, 0.0, early or d.disarm_due)
        return _FLYING

    @staticmethod
    def outer_loops(dt: float, b, ref_roll: float, ref_pitch: float, ref_height_m: float | None, yaw: float,
                    z_up: float, vel: tuple, engage: bool,
                    aided: bool = True) -> tuple[float, float, float, float | None]:
        """Height hold (through ``v_z``) and horizontal velocity hold (through the attitude references), in
        the paper's frame, with the holds of binding ``b``: ``(ref_roll, ref_pitch, v_z, ref_height_m)``.
        Without a height reference given, the first step that ``engage``s (armed, in flight) takes the
        height there. The velocity hold acts while no attitude setpoint is given (an attitude setpoint flies
        that attitude; setting roll and pitch back to 0 resumes it), and only while the horizontal velocity is
        ``aided`` (GPS: dead reckoning would steer the vehicle after its own drift)."""
        v_z = 0.0
        if b.height_hold is not None and (ref_height_m is not None or engage):
            if ref_height_m is None:
                ref_height_m = z_up
            v_z = b.height_hold.update(dt, ref_height_m, z_up, vel[2])
        if b.velocity_hold is not None and aided and ref_roll == 0.0 and ref_pitch == 0.0:
            ref_roll, ref_pitch = b.velocity_hold.update(dt, ref_roll, ref_pitch, yaw, vel[0], vel[1])
        return ref_roll, ref_pitch, v_z, ref_height_m
