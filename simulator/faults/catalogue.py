"""The fault catalogue: every fault the simulator can inject, its arguments with their ranges and units, and
what it does. One declaration serves the scenario files' ``[[simulator.events]]`` (``simulator/faults/timeline.py``),
the ground station's ``vtav gcs fault`` (its arguments are checked here, by the simulator), and the docs
(``docs/simulator.md`` lists the same table: :func:`markdown_table` writes it).

Axes: sensor faults are in the body FRD frame the sensors report in (x forward, y right, z down), GPS faults in
NED; ``torque_disturbance`` is in the paper's body frame (roll about x forward, pitch about y left, yaw about z
up), as the attitude the paper and the logs speak of. The simulator applies the faults (``simulator/world.py``
for the vehicle and the sensors, ``simulator/app.py`` for the datagrams, the link and the process).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

#: the longest delay of the simulator's link, ms: ``[simulator.link]``, ``--link-delay-ms`` and the link fault
LINK_MAX_MS = 10000.0


class FaultError(ValueError):
    """A fault or an argument that is not accepted; the message says what is, and ``key`` which entry it was."""

    def __init__(self, key: str, value: object, accepted: str) -> None:
        self.key, self.value, self.accepted = key, value, accepted
        super().__init__(f"{key} = {value!r} is not valid; accepted: {accepted}")


@dataclass(frozen=True)
class Arg:
    """One argument of a fault: ``default`` None means it must be given."""

    name: str
    lo: float
    hi: float
    default: float | None = None
    unit: str = ""
    integer: bool = False
    doc: str = ""

    def accepted(self) -> str:
        kind = "an integer" if self.integer else "a number"
        return f"{kind} in [{self.lo:g} .. {self.hi:g}]" + (f" {self.unit}" if self.unit else "")


@dataclass(frozen=True)
class Fault:
    """One fault of the catalogue: its name, what it acts on, its arguments, and what it does."""

    name: str
    group: str  # actuators, sensors, world, link, process
    doc: str
    args: tuple[Arg, ...] = ()
    realtime_only: bool = False

    def arg(self, name: str) -> Arg | None:
        return next((a for a in self.args if a.name == name), None)


def _xyz(prefix: str, unit: str, bound: float, what: str) -> tuple[Arg, ...]:
    return tuple(Arg(f"{axis}_{unit}", -bound, bound, 0.0, unit.replace("_", "/"), doc=f"{what}, {axis} axis")
                 for axis in prefix)


_PROB = "a probability per datagram"
CATALOGUE: tuple[Fault, ...] = (
    Fault("fan_thrust", "actuators", "the fan's thrust is `scale` times what its speed gives (a damaged rotor)",
          (Arg("fan", 0, 2, None, integer=True, doc="fan 0 (front), 1 or 2"),
           Arg("scale", 0.0, 2.0, None, doc="thrust factor: 0.7 is 70 %"))),
    Fault("fan_stuck", "actuators", "the fan holds the speed command it had when the fault began",
          (Arg("fan", 0, 2, None, integer=True, doc="fan 0 (front), 1 or 2"),)),
    Fault("tilt_offset", "actuators", "a tilt servo's zero is shifted: the fan tilts `offset_rad` more than "
          "commanded", (Arg("servo", 1, 2, None, integer=True, doc="the tilt servo of fan 1 or fan 2"),
                        Arg("offset_rad", -0.5, 0.5, None, "rad", doc="added to the commanded tilt"))),
    Fault("lag", "actuators", "the rotors' first-order lag has bandwidth `lag_rad_s` (0: no lag)",
          (Arg("lag_rad_s", 0.0, 1e4, None, "rad/s", doc="bandwidth of lambda/(s + lambda)"),)),
    Fault("gyro_bias", "sensors", "a bias is added to the gyro", _xyz("xyz", "rad_s", 10.0, "bias")),
    Fault("gyro_stuck", "sensors", "the gyro repeats the reading it had when the fault began"),
    Fault("gyro_noise", "sensors", "the gyro's white noise is `scale` times its configured density (extra noise "
          "on the faults' own random stream, so also with `noise = false`)",
          (Arg("scale", 1.0, 1000.0, None, doc="factor on the gyro's noise density"),)),
    Fault("accel_bias", "sensors", "a bias is added to the accelerometer", _xyz("xyz", "m_s2", 50.0, "bias")),
    Fault("imu_dropout", "sensors", "HIL_SENSOR still goes out, with the IMU's bits (accel, gyro, mag) cleared "
          "from `fields_updated` and the last readings repeated: the IMU is silent, the barometer is not"),
    Fault("mag_disturbance", "sensors", "a field is added to the magnetometer (a motor's current, a steel roof)",
          _xyz("xyz", "gauss", 2.0, "added field")),
    Fault("baro_drift", "sensors", "the barometer's altitude is off by `offset_m` plus `rate_m_s` times the time "
          "since the fault began (the pressure follows it)",
          (Arg("rate_m_s", -10.0, 10.0, 0.0, "m/s", doc="drift rate"),
           Arg("offset_m", -1000.0, 1000.0, 0.0, "m", doc="step at the start"))),
    Fault("gps_loss", "sensors", "no HIL_GPS is sent"),
    Fault("gps_jump", "sensors", "the GPS position is offset (a multipath jump); its velocity is not",
          tuple(Arg(f"{axis}_m", -1e4, 1e4, 0.0, "m", doc=f"offset, {axis}") for axis in ("north", "east", "down"))),
    Fault("torque_disturbance", "world", "an external body torque (paper's frame): a step, or a gust rising over "
          "`rise_s` from the start and falling over `fall_s` to the end (the end of the window; a clear or a "
          "window shorter than the ramps cuts it at once)",
          tuple(Arg(f"{axis}_nm", -100.0, 100.0, 0.0, "N m", doc=f"torque about the {axis} axis")
                  for axis in ("roll", "pitch", "yaw"))
          + (Arg("rise_s", 0.0, 600.0, 0.0, "s", doc="ramp up (0: a step)"),
             Arg("fall_s", 0.0, 600.0, 0.0, "s", doc="ramp down before the end (0: a step)"))),
    Fault("link", "link", "the simulator's link gets the `[simulator.link]` faults for the window (both "
          "directions; what is not given is 0)",
          tuple(Arg(k, 0.0, 0.999 if k in ("loss", "corrupt") else 1.0, 0.0, doc=_PROB)
                for k in ("loss", "duplicate", "reorder", "late", "corrupt"))
          + tuple(Arg(k, 0.0, LINK_MAX_MS, 0.0, "ms", doc="milliseconds") for k in ("delay_ms", "jitter_ms",
                                                                                     "late_ms"))),
    Fault("command_loss", "link", "the autopilot's commands do not reach the actuators (a host that holds the "
          "autopilot up, a radio link that is down): with `zero` 1 the thrust is cut, as the stale action 'zero' "
          "does, with 0 the command in force when the window began is held. In lockstep each step is still "
          "answered, and the answer dropped: the run stays deterministic",
          (Arg("zero", 0, 1, 1, integer=True, doc="1: cut the thrust; 0: hold the last command"),)),
    Fault("pause", "process", "the simulator stops for `ms` of wall time, as a stalled host would; it does not "
          "catch up: beyond 20 ms its clock slips by the pause (counted as `realtime_slips`). Real time only",
          (Arg("ms", 1.0, 10000.0, None, "ms", doc="wall time stopped"),), realtime_only=True),
)
BY_NAME: dict[str, Fault] = {f.name: f for f in CATALOGUE}
NAMES: tuple[str, ...] = tuple(BY_NAME)
#: bit i of the log's ``faults`` column: fault NAMES[i] is active
BITS: dict[str, int] = {name: 1 << i for i, name in enumerate(NAMES)}


def lookup(name: object, key: str = "fault") -> Fault:
    """The fault called ``name``, or FaultError naming what is accepted."""
    if not isinstance(name, str) or name not in BY_NAME:
        raise FaultError(key, name, "one of " + ", ".join(NAMES))
    return BY_NAME[name]


def check_args(fault: Fault, given: dict, key: str = "fault") -> dict[str, float]:
    """Every argument of ``fault`` as a number (given ones checked, the others their default), or FaultError
    naming the first that is not accepted: an unknown name, a value that is not a number in range, a missing
    one."""
    out: dict[str, float] = {}
    for name, value in given.items():
        a = fault.arg(name)
        if a is None:
            known = ", ".join(x.name for x in fault.args) or "none"
            raise FaultError(f"{key}.{name}", value, f"the arguments of {fault.name}: {known}")
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) \
            and a.lo <= value <= a.hi and (not a.integer or float(value).is_integer())
        if not ok:
            raise FaultError(f"{key}.{name}", value, a.accepted())
        out[name] = int(value) if a.integer else float(value)
    for a in fault.args:
        if a.name not in out:
            if a.default is None:
                raise FaultError(f"{key}.{a.name}", "<missing>", f"{a.accepted()} (required by {fault.name})")
            out[a.name] = a.default
    return out


def describe(fault: Fault) -> dict:
    """A fault as plain data (the ground station's ``fault list``)."""
    return {"name": fault.name, "group": fault.group, "doc": fault.doc, "realtime_only": fault.realtime_only,
            "args": [{"name": a.name, "min": a.lo, "max": a.hi, "default": a.default, "unit": a.unit,
                      "integer": a.integer, "doc": a.doc} for a in fault.args]}


def markdown_table() -> str:
    """The catalogue as the Markdown table of ``docs/simulator.md``."""
    rows = ["| fault | what it does | arguments |", "|---|---|---|"]
    for f in CATALOGUE:
        args = "; ".join(f"`{a.name}` {a.accepted()}" + ("" if a.default is None else f", default {a.default:g}")
                         for a in f.args) or "none"
        rows.append(f"| `{f.name}` | {f.doc} | {args} |")
    return "\n".join(rows)
