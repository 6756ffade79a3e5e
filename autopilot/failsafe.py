"""Failsafe monitors: sensor timeout, attitude limit, estimator self-disagreement; each reported and recovering."""

from __future__ import annotations

from dataclasses import dataclass, field

ACTIONS = {0: "zero", 1: "trim", 2: "hold"}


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
