"""The settings of a run that both processes must share, decided once by the scenario's ``[simulator]`` table:
``sensor_rate_hz`` (each sensor sample is one control step, so it is also the autopilot's control rate) and
``kinematics`` (the autopilot's estimator follows the simulator's).

The simulator's configuration reads the two keys with :func:`parse`; the runners (``vtav scenario``,
``vtav sitl``, the docker entry point through ``vtav sim --print-run-settings``) hand the values the
simulator will use to the autopilot as ``--rate`` and ``--kinematics`` (:meth:`RunSettings.as_args`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from plumbing.schema import Section, read_section
from protocols.kinds import Kinematics

#: The rate and the kinematics of a scenario that does not name them (and of an autopilot given neither).
DEFAULT_RATE_HZ = 1000.0
DEFAULT_KINEMATICS = Kinematics.QUATERNION
#: The sensor rates a scenario may ask for, Hz (inclusive).
RATE_RANGE_HZ = (1.0, 20000.0)
#: The simulator's home (``[simulator.sensors]`` ``home_lat_deg``, ``home_lon_deg``, ``home_alt_amsl_m``): its
#: default (PX4's SITL home) and the accepted range of each.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
HOME_KEYS = ("home_lat_deg", "home_lon_deg", "home_alt_amsl_m")
HOME_RANGES = ((-89.0, 89.0), (-180.0, 180.0), (-400.0, 9000.0))


@dataclass(frozen=True)
class RunSettings:
    """The control (= sensor) rate in Hz and the attitude kinematics of a run; where the ground is.

    ``home`` is the ground under the simulator's start point, ``(lat_deg, lon_deg, alt_m)`` (the origin of
    the autopilot's local frame; None: the autopilot takes its first fix), ``ground`` whether there is one
    (the paper's runs fall freely from 1000 m: never landed)."""

    rate_hz: float = DEFAULT_RATE_HZ
    kinematics: Kinematics = DEFAULT_KINEMATICS
    home: tuple[float, float, float] | None = None
    ground: bool = True

    def as_args(self) -> list[str]:
        """The autopilot's command-line options for these settings: ``--rate R --kinematics K`` and, when
        known, ``--home LAT,LON,ALT`` and ``--no-ground``."""
        args = ["--rate", repr(float(self.rate_hz)), "--kinematics", Kinematics(self.kinematics).value]
        if self.home is not None:
            args += ["--home", ",".join(repr(float(v)) for v in self.home)]
        if not self.ground:
            args.append("--no-ground")
        return args


def parse_home(text: str) -> tuple[float, float, float]:
    """``LAT,LON,ALT`` (degrees, degrees, metres above mean sea level); ValueError saying what is accepted."""
    try:
        lat, lon, alt = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"home {text!r} is not accepted; accepted: LAT,LON,ALT (degrees, degrees, metres)") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 <= alt <= 20000.0):
        raise ValueError(f"home {text!r} is out of range; accepted: latitude -90..90, longitude -180..180 degrees, "
                         "altitude -1000..20000 m")
    return lat, lon, alt


def parse(section: Section) -> RunSettings:
    """The two keys of a ``[simulator]`` section (other keys are left to the simulator's configuration)."""
    kinematics = section.choice("kinematics", DEFAULT_KINEMATICS.value, Kinematics.names())
    rate = section.number("sensor_rate_hz", DEFAULT_RATE_HZ, *RATE_RANGE_HZ)
    ground = section.boolean("ground", True)
    sensors = Section(section.data.get("sensors"), section.source, "simulator.sensors")  # (the simulator checks it)
    home = tuple(sensors.number(k, d, *r) for k, d, r in zip(HOME_KEYS, DEFAULT_HOME, HOME_RANGES, strict=True))
    return RunSettings(rate_hz=rate, kinematics=Kinematics(kinematics), home=home, ground=ground)


def read(path: str | Path) -> RunSettings:
    """The run settings of a scenario file (its ``[simulator]`` table; ConfigError when one is bad)."""
    data, source = read_section(path, "simulator")
    return parse(Section(data, source, "simulator"))


def resolve(path: str | Path, rate_hz: float | None = None, kinematics: str | None = None) -> RunSettings:
    """The values given (a runner's ``--rate`` and ``--kinematics``); what is not given, from the scenario
    file (read only then), whose table falls back on the defaults."""
    if rate_hz and kinematics:
        return RunSettings(rate_hz=float(rate_hz), kinematics=Kinematics(kinematics))
    scenario = read(path)
    return RunSettings(rate_hz=float(rate_hz) if rate_hz else scenario.rate_hz,
                       kinematics=Kinematics(kinematics) if kinematics else scenario.kinematics,
                       home=scenario.home, ground=scenario.ground)
