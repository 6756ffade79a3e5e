"""The names the processes, the runners and the ground station share, declared once as enumerations: the
attitude laws (the order of ``CTL_TYPE``), the attitude sources (the order of ``EST_MODE``), the attitude
kinematics of a run, the flight modes and battery levels, and how a process ends (its exit code, the
``reason`` and ``outcome`` of its result file).

The members are ``str`` (``int`` for the exit codes) enumerations: they compare equal to, and hash like, their
values, so JSON files, command lines and zenoh payloads carry the plain values and a plain ``"sac"`` finds
``ControllerKind.SAC`` in a dict. Their ``repr`` is the enum's: write ``str(member)`` or ``member.value`` in
messages that quote a value.
"""

from __future__ import annotations

import enum
import math
import numbers
from typing import Self


class Names(enum.StrEnum):
    """A closed set of names; the base of the vocabularies below (no members of its own)."""

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The plain values in declaration order (argparse ``choices``, messages that list what is accepted)."""
        return tuple(m.value for m in cls)


class ParamChoice(Names):
    """Names chosen by an ``int`` parameter: the position of a member in its declaration is the parameter's
    value (its ``code``), also the code the MAVLink controller status carries."""

    @property
    def code(self) -> int:
        """The value of the parameter that selects this member (0, 1, ... in declaration order)."""
        return type(self)._member_names_.index(self._name_)

    @classmethod
    def from_code(cls, code: object) -> Self:
        """The member a parameter value selects; ValueError (saying what is accepted) for anything else."""
        members = list(cls)
        ok = (not isinstance(code, bool) and isinstance(code, numbers.Real) and math.isfinite(float(code))
              and float(code).is_integer() and 0 <= int(code) < len(members))
        if not ok:
            accepted = ", ".join(f"{i} = {m.value}" for i, m in enumerate(members))
            raise ValueError(f"{code!r} is not a choice of {cls.__name__}; accepted: {accepted}")
        return members[int(code)]


class ControllerKind(ParamChoice):
    """The attitude law; its order is ``CTL_TYPE`` (0 = SAC, the paper's proposed law; 1 = the comparison PID)."""

    SAC = "sac"
    PID = "pid"


class EstimatorMode(ParamChoice):
    """The attitude source; its order is ``EST_MODE`` (0 = the EKF on IMU/mag/GPS; 1 = the simulator's truth)."""

    IMU = "imu"
    TRUTH = "truth"


class Kinematics(Names):
    """How attitude is integrated, in the simulator and in the autopilot's estimator alike: ``quaternion``
    (rigid-body kinematics) or ``paper`` (Euler-angle rates taken as body rates, angles carried unwrapped)."""

    QUATERNION = "quaternion"
    PAPER = "paper"


#: The attitude laws in the order of ``CTL_TYPE``.
CONTROLLER_KINDS: tuple[ControllerKind, ...] = tuple(ControllerKind)
#: The attitude sources in the order of ``EST_MODE``.
ESTIMATOR_MODES: tuple[EstimatorMode, ...] = tuple(EstimatorMode)
#: The kinematics, the default first.
KINEMATICS: tuple[Kinematics, ...] = tuple(Kinematics)


class FlightMode(Names):
    """What the vehicle is doing (``autopilot/commander/flight.py``): flying the operator's setpoints, taking off,
    landing, or armed on the ground with the rotors at idle."""

    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    IDLE = "idle"


class BatteryLevel(Names):
    """How the autopilot judges its battery (``autopilot/commander/battery.py``): not reported (yet), above
    ``BAT_LOW_THR``, at or below it, at or below ``BAT_CRIT_THR``, or empty (the pack says it has cut off)."""

    UNKNOWN = "unknown"
    OK = "ok"
    LOW = "low"
    CRITICAL = "critical"
    EMPTY = "empty"


class ExitCode(enum.IntEnum):
    """The exit status of the simulator and the autopilot processes (``vtav sim``, ``vtav autopilot``)."""

    OK = 0  # ran to its end, or was stopped (by a signal, or while waiting for a peer)
    CRASHED = 1  # an exception nobody caught (Python's own status); the result file says it
    REFUSED = 2  # refused at start: arguments, scenario, parameters, a port in use, a required interface
    DIVERGED = 3  # simulator: the state is not finite, or an angle went beyond max_angle_rad
    NO_AUTOPILOT = 4  # simulator: no autopilot appeared within --wait
    AUTOPILOT_LOST = 5  # simulator, lockstep: no reply for --give-up seconds
    SIMULATOR_LOST = 6  # autopilot, lockstep: no sensor data for --give-up seconds after it had come


class SimOutcome(Names):
    """The ``outcome`` of ``simulator.json``."""

    COMPLETED = "completed"  # ran its duration (the reason: "ran N s")
    STOPPED = "stopped"  # stopped by a signal or while waiting for an autopilot (exit code 0)
    ABORTED = "aborted"  # ended early with a non-zero exit code; the reason says why


class ExitReason(Names):
    """The fixed ``reason`` texts of ``autopilot.json`` and ``simulator.json`` (the others are built from
    what happened: :func:`crash_reason`, and the simulator's "ran N s" or the cause of an abort)."""

    STOPPED = "stopped"  # the loop ended without saying why (the value before it runs)
    SIMULATOR_FINISHED = "simulator finished"  # the autopilot saw the simulator's FINISHED heartbeat
    STOPPED_BY_SIGNAL = "stopped by signal"  # SIGTERM or SIGINT
    SIMULATOR_SILENT = "simulator silent"  # lockstep: no sensor data for --give-up seconds (ExitCode.SIMULATOR_LOST)
    CRASHED = "crashed"  # the prefix of crash_reason()


def crash_reason(exc: BaseException) -> str:
    """The ``reason`` of a process that ended on an exception: ``crashed: TypeName: message``."""
    return f"{ExitReason.CRASHED.value}: {type(exc).__name__}: {exc}"
