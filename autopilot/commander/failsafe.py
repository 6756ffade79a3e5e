"""Failsafe monitors: sensor timeout, attitude limit, estimator self-disagreement, a law in a limit cycle
(saturated rotor commands); each reported and recovering."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

from autopilot.messages import QUIET, MonitorReport
from plumbing.bounded_log import BoundedLog

#: FS_ACTION: what a tripped monitor does (docs/parameters.md, "Failsafe actions"). ``land`` keeps the law
#: flying, level, and lands (flight.py); while the IMU is silent no law can fly, so it descends blind at
#: FS_DESC_THR of the hover thrust. The others are for experiments: zero thrust, the trim speeds, or the
#: last command held.
ACTIONS = {0: "zero", 1: "trim", 2: "hold", 3: "land"}
#: The attitude and estimator monitors clear after their condition has been clear this long (s, run time);
#: the sensor timeout clears with the first new IMU sample.
CLEAR_AFTER_S = 1.0
#: The saturation monitor trips when the running share of saturated steps exceeds this.
SATURATED_SHARE = 0.5
#: Failsafe transitions kept (the newest); the trips are counted without bound
EVENTS_KEPT = 1000


class FailsafeSettings(NamedTuple):
    """The monitors' settings (from ``FS_*``, through the binding)."""

    sensor_timeout_s: float
    action: str  # one of ACTIONS' values
    attitude: bool
    attitude_max_rad: float
    estimator: bool
    estimator_max: float
    descent_scale: float = 0.95  # rotor speeds over trim of a blind descent: sqrt(FS_DESC_THR)
    saturation: bool = False  # FS_SAT_EN
    saturation_time_s: float = 0.3  # FS_SAT_TIME: time constant of the running share of saturated steps
    omega_max_rad_s: float = 10.0  # VEH_OMEGA_MAX: a law's rotor command at or beyond it (or at 0) is saturated


@dataclass
class Failsafe:
    """Which monitors are tripped; ``action`` is the configured response while any is."""

    active: dict = field(default_factory=lambda: {"sensor_timeout": False, "attitude": False, "estimator": False,
                                                  "saturation": False})
    # (t_s, name, entered?), the newest EVENTS_KEPT (a monitor that chatters for hours is counted, not kept)
    events: BoundedLog = field(default_factory=lambda: BoundedLog(EVENTS_KEPT))
    trips: int = 0
    trips_by: dict = field(default_factory=dict)  # monitor -> trips so far
    saturated_share: float = 0.0  # running share of the steps whose law's rotor commands were saturated
    # called on every change, ``on_change(name, entered, t_s, message)`` (the core's event for observers)
    on_change: Callable[[str, bool, float, str], None] | None = None

    _ok_since: dict = field(default_factory=dict)  # monitor -> run time its condition was last seen clear

    def set(self, name: str, tripped: bool, t_s: float, detail="", clear_after_s: float = 0.0) -> str | None:
        """Update one monitor; returns a message on a change. A tripped monitor clears once its condition has
        been clear for ``clear_after_s`` (a judgement at the edge of its limit must not chatter)."""
        if tripped:
            self._ok_since.pop(name, None)
        elif self.active[name] and clear_after_s > 0.0:
            since = self._ok_since.setdefault(name, t_s)
            if t_s - since < clear_after_s:
                return None
        if self.active[name] == tripped:
            return None
        self.active[name] = tripped
        self.events.append((t_s, name, tripped))
        if tripped:
            self.trips += 1
            self.trips_by[name] = self.trips_by.get(name, 0) + 1
            detail = detail() if callable(detail) else detail  # the monitors' run every step: said only here
            msg = f"failsafe {name} entered at t={t_s:.3f} s{': ' + detail if detail else ''}"
        else:
            msg = f"failsafe {name} cleared at t={t_s:.3f} s"
        if self.on_change is not None:
            self.on_change(name, tripped, t_s, msg)
        return msg

    @property
    def any(self) -> bool:
        return any(self.active.values())

    def names(self) -> list[str]:
        return [k for k, v in self.active.items() if v]

    # --- the monitors, evaluated by the core in flight ------------------------------------------------
    def check_attitude(self, t_s: float, roll: float, pitch: float, limit: float) -> str | None:
        return self.set("attitude", max(abs(roll), abs(pitch)) > limit, t_s,
                        lambda: f"tilt beyond {limit:g} rad", CLEAR_AFTER_S)

    def check_estimator(self, t_s: float, innovation: float, limit: float) -> str | None:
        return self.set("estimator", innovation > limit, t_s,
                        lambda: f"normalised innovation {innovation:.3g} > {limit:g}", CLEAR_AFTER_S)

    def check_sensors(self, tripped: bool, t_s: float, waited_s: float) -> str | None:
        return self.set("sensor_timeout", tripped, t_s, lambda: f"no new IMU data for {waited_s:.3f} s")

    def check_saturation(self, t_s: float, dt: float, law_cmd: tuple | None, fs: FailsafeSettings) -> MonitorReport:
        """A law in a limit cycle: its rotor commands (``law_cmd``, the last step's before any failsafe
        output; None when no law flew it) saturated, a rotor at or below 0 or one at or beyond
        ``omega_max_rad_s`` while another is not, in more than SATURATED_SHARE of a running share with time
        constant ``saturation_time_s`` (all rotors at full speed, a vehicle recovering from a fall, is not
        a limit cycle). An adaptive law whose gain has run to
        a bound set for less delay than the loop has (a command delay, a host that holds the loop up)
        chatters between the rotors' limits so, and its mean thrust climbs. Each time the share passes the
        mark, the report says ``limit_cycle`` (the core lowers the gain's bound) and the share starts again
        from 0; the monitor clears CLEAR_AFTER_S after the last such trip. The report's ``said``: the message
        of a change (QUIET: nothing changed, no limit cycle)."""
        w = fs.omega_max_rad_s
        lo, hi = (min(law_cmd), max(law_cmd)) if law_cmd is not None else (1.0, 0.0)
        sat = lo <= 0.0 or (hi >= w and lo < w)
        share = self.saturated_share + ((1.0 if sat else 0.0) - self.saturated_share) * min(
            1.0, dt / fs.saturation_time_s)
        tripped = share > SATURATED_SHARE
        self.saturated_share = 0.0 if tripped else share
        msg = self.set("saturation", tripped, t_s,
                       lambda: f"rotor commands saturated in {share:.0%} of the last {fs.saturation_time_s:g} s",
                       CLEAR_AFTER_S)
        if msg is None and not tripped:
            return QUIET
        return MonitorReport((msg,) if msg else (), tripped)

    def monitor(self, t_s: float, roll: float, pitch: float, fs: FailsafeSettings, innovation,
                dt: float = 0.0, law_cmd: tuple | None = None) -> MonitorReport:
        """The in-flight monitors the settings turn on (``innovation``: a callable giving the estimator's
        largest normalised innovation, or None for an estimator without one; ``law_cmd``:
        :meth:`check_saturation`'s): the messages of changes, and a limit cycle, for the core to act on."""
        a = self.check_attitude(t_s, roll, pitch, fs.attitude_max_rad) if fs.attitude else None
        e = self.check_estimator(t_s, innovation(), fs.estimator_max) if fs.estimator and innovation else None
        s = self.check_saturation(t_s, dt, law_cmd, fs) if fs.saturation else QUIET
        if a is None and e is None:
            return s
        return MonitorReport([m for m in (a, e, *s.said) if m], s.limit_cycle)

    def output(self, fs: FailsafeSettings, cmd: tuple, trim: tuple, last: tuple) -> tuple:
        """The rotor commands while a monitor is tripped (``cmd``: the law's): zero thrust, trim thrust, the
        last command, or (land) the law's own, except while the IMU is silent: trim at the blind descent."""
        action = fs.action
        if action == "zero":
            return (0.0, 0.0, 0.0)
        if action == "trim":
            return trim
        if action == "land":
            if self.active["sensor_timeout"]:
                return tuple(w * fs.descent_scale for w in trim)
            return cmd
        return last
