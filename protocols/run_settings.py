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

from protocols.kinds import Kinematics
from protocols.schema import Section, read_section

#: The rate and the kinematics of a scenario that does not name them (and of an autopilot given neither).
DEFAULT_RATE_HZ = 1000.0
DEFAULT_KINEMATICS = Kinematics.QUATERNION
#: The sensor rates a scenario may ask for, Hz (inclusive).
RATE_RANGE_HZ = (1.0, 20000.0)


@dataclass(frozen=True)
class RunSettings:
    """The control (= sensor) rate in Hz and the attitude kinematics of a run."""

    rate_hz: float = DEFAULT_RATE_HZ
    kinematics: Kinematics = DEFAULT_KINEMATICS

    def as_args(self) -> list[str]:
        """The autopilot's command-line options for these settings: ``--rate R --kinematics K``."""
        return ["--rate", repr(float(self.rate_hz)), "--kinematics", Kinematics(self.kinematics).value]


def parse(section: Section) -> RunSettings:
    """The two keys of a ``[simulator]`` section (other keys are left to the simulator's configuration)."""
    kinematics = section.choice("kinematics", DEFAULT_KINEMATICS.value, Kinematics.names())
    rate = section.number("sensor_rate_hz", DEFAULT_RATE_HZ, *RATE_RANGE_HZ)
    return RunSettings(rate_hz=rate, kinematics=Kinematics(kinematics))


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
                       kinematics=Kinematics(kinematics) if kinematics else scenario.kinematics)
