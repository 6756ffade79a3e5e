"""The battery as the autopilot sees it (not in the paper): the pack's BATTERY_STATUS from the simulator, judged
against the declared thresholds (``BAT_*``), and the low-battery failsafe.

- **Levels** (:class:`~protocols.kinds.BatteryLevel`): ``unknown`` until a report gives the remaining charge,
  ``ok``, ``low`` at or below ``BAT_LOW_THR`` of the capacity remaining, ``critical`` at or below
  ``BAT_CRIT_THR`` (a threshold of 0 turns its level off), ``empty`` once the pack says it has cut off (charge
  state FAILED). The remaining charge is the pack's own, as a smart battery reports it (a whole percent), not
  an estimate from the voltage.
- **Warning**: every change of level is said: on the console, and as STATUSTEXT on the ground-station link
  (warning for low, critical for critical, emergency for empty).
- **Critical action** (``BAT_CRIT_ACT``): 1 = land where the vehicle is, 0 = warn only. The monitor returns the
  decision; the core submits it as the operator's land command (``vtav gcs land``) through the one command
  path, with source ``battery`` (applied at the next step boundary), on the
  first report at the critical level (or empty) that finds the vehicle armed and flying (holding or taking
  off). It needs the height hold, as any landing does: without it, it is refused and the reason is in the
  command log. It is asked for once: an operator may fly on (a height setpoint ends a landing), and the
  vehicle does not land by itself again until the level has been left and entered again.
- **Arming** is refused at the critical level and empty (``battery: critical (6 % remaining)``), as a
  pre-arm check.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from protocols.hil import BatteryReading
from protocols.kinds import BatteryLevel, FlightMode

#: BAT_CRIT_ACT: what the critical level does
CRITICAL_ACTIONS = {0: "warn", 1: "land"}
#: A threshold holds at the whole percent it names (0.07 means 7 %, and 7 % is critical)
_EPS = 1e-9


class BatterySettings(NamedTuple):
    """The thresholds and the critical action (``BAT_*``, through the binding)."""

    low: float  # BAT_LOW_THR, fraction of the capacity
    critical: float  # BAT_CRIT_THR, fraction of the capacity (<= low)
    action: str  # one of CRITICAL_ACTIONS' values


class BatteryRecord(NamedTuple):
    """The battery in a step's record and the core's status; the fields are named as the telemetry fields
    (docs/protocol.md). None where the pack does not say (and before its first report)."""

    battery_v: float | None  # under load
    battery_a: float | None
    battery_used_ah: float | None
    battery_used_wh: float | None
    battery_remaining: float | None  # fraction of the capacity, 0 .. 1
    battery_level: BatteryLevel


UNKNOWN = BatteryRecord(None, None, None, None, None, BatteryLevel.UNKNOWN)
#: the levels at which the vehicle should be on the ground
GROUNDING = (BatteryLevel.CRITICAL, BatteryLevel.EMPTY)
#: the flight modes in which the vehicle is flying and not already coming down (the critical action lands)
FLYING = (FlightMode.HOLD, FlightMode.TAKEOFF)


def judge(reading: BatteryReading, s: BatterySettings) -> BatteryLevel:
    """The level of a report under the thresholds ``s``."""
    if reading.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_FAILED:
        return BatteryLevel.EMPTY
    r = reading.remaining
    if r is None:
        return BatteryLevel.UNKNOWN
    if s.critical > 0.0 and r <= s.critical + _EPS:  # a threshold of 0 is no level at all
        return BatteryLevel.CRITICAL
    if s.low > 0.0 and r <= s.low + _EPS:
        return BatteryLevel.LOW
    return BatteryLevel.OK


def describe(rec: BatteryRecord) -> str:
    """One line for the console and a STATUSTEXT (under 50 characters): ``battery low: 15 % remaining, 44.1 V``."""
    if rec.battery_level == BatteryLevel.EMPTY:
        return "battery empty: the pack has cut off"
    text = f"battery {rec.battery_level}"
    if rec.battery_remaining is not None:
        text += f": {rec.battery_remaining * 100:.0f} % remaining"
        if rec.battery_v is not None:
            text += f", {rec.battery_v:.1f} V"
    return text


class BatteryMonitor:
    """The level of the battery and its failsafe.

    Parameters
    ----------
    say : callable
    """

    def __init__(self, say: Callable[[str], None] = print) -> None:
        self.say = say
        self.record = UNKNOWN
        self._acted = False  # the critical action was taken in this episode at the critical level

    @property
    def level(self) -> BatteryLevel:
        return self.record.battery_level

    def update(self, reading: BatteryReading, s: BatterySettings, armed: bool, mode: FlightMode,
               t_s: float) -> str | None:
        """A report of the pack (``armed`` and in flight ``mode`` now): its level, said when it changes; the
        critical action when it is due (``'land'``, once per episode at the critical level: the core submits
        it), else None."""
        level = judge(reading, s)
        prev = self.record.battery_level
        wh = None if reading.energy_j is None else reading.energy_j / 3600.0
        self.record = BatteryRecord(reading.voltage_v, reading.current_a, reading.consumed_ah, wh, reading.remaining,
                                    level)
        if level not in GROUNDING:
            self._acted = False
        due = level in GROUNDING and s.action == "land" and armed and mode in FLYING and not self._acted
        if level != prev:
            when = "before release:" if t_s < 0 else f"t={t_s:.3f} s"
            self.say(f"{when} {describe(self.record)}" + (": landing" if due else ""))
        if due:
            self._acted = True
            return "land"
        return None

    def arming_refusal(self) -> str | None:
        """The pre-arm check of the battery: why arming is refused now, or None."""
        rec = self.record
        if rec.battery_level not in GROUNDING:
            return None
        if rec.battery_level == BatteryLevel.EMPTY:
            return "battery: empty"
        return f"battery: critical ({rec.battery_remaining * 100:.0f} % remaining)"
