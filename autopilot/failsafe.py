"""Failsafe monitors: sensor timeout, attitude limit, estimator self-disagreement; each reported and recovering."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

ACTIONS = {0: "zero", 1: "trim", 2: "hold"}


class FailsafeSettings(NamedTuple):
    """The monitors' settings (from ``FS_*``, through the binding)."""

    sensor_timeout_s: float
    action: str  # one of ACTIONS' values
    attitude: bool
    attitude_max_rad: float
    estimator: bool
    estimator_max: float


@dataclass
class Failsafe:
    """Which monitors are tripped; ``action`` is the configured response while any is."""

    active: dict = field(default_factory=lambda: {"sensor_timeout": False, "attitude": False, "estimator": False})
    events: list = field(default_factory=list)  # (t_s, name, entered?) for the log and telemetry
    trips: int = 0

    def set(self, name: str, tripped: bool, t_s: float, detail: str = "") -> str | None:
        """Update one monitor; returns a message on a change."""
        if self.active[name] == tripped:
            return None
        self.active[name] = tripped
        self.events.append((t_s, name, tripped))
        if tripped:
            self.trips += 1
            return f"failsafe {name} entered at t={t_s:.3f} s{': ' + detail if detail else ''}"
        return f"failsafe {name} cleared at t={t_s:.3f} s"

    @property
    def any(self) -> bool:
        return any(self.active.values())

    def names(self) -> list[str]:
        return [k for k, v in self.active.items() if v]

    # --- the monitors, evaluated by the core in flight ------------------------------------------------
    def check_attitude(self, t_s: float, roll: float, pitch: float, limit: float) -> str | None:
        return self.set("attitude", max(abs(roll), abs(pitch)) > limit, t_s, f"tilt beyond {limit:g} rad")

    def check_estimator(self, t_s: float, innovation: float, limit: float) -> str | None:
        return self.set("estimator", innovation > limit, t_s, f"normalised innovation {innovation:.3g} > {limit:g}")

    def check_sensors(self, tripped: bool, t_s: float, waited_s: float) -> str | None:
        return self.set("sensor_timeout", tripped, t_s, f"no HIL_SENSOR for {waited_s:.3f} s")

    def monitor(self, t_s: float, roll: float, pitch: float, fs: FailsafeSettings, innovation) -> list[str]:
        """The in-flight monitors the settings turn on (``innovation``: a callable giving the estimator's
        largest normalised innovation, or None for an estimator without one); the messages of changes."""
        out = []
        if fs.attitude:
            out.append(self.check_attitude(t_s, roll, pitch, fs.attitude_max_rad))
        if fs.estimator and innovation is not None:
            out.append(self.check_estimator(t_s, innovation(), fs.estimator_max))
        return [m for m in out if m]

    @staticmethod
    def output(action: str, cmd: tuple, trim: tuple, last: tuple) -> tuple:
        """The rotor commands while a monitor is tripped: zero thrust, trim thrust, or the last command."""
        if action == "zero":
            return (0.0, 0.0, 0.0)
        if action == "trim":
            return trim
        return last
