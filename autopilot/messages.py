"""The messages between the stages of the autopilot's step (``core.py``), as PX4's uORB topics between its
modules: each stage takes messages and returns one, and a reader of ``Autopilot.step`` learns here what
travels between them.

One sample, stage by stage (``docs/architecture.md``, "One sample, stage by stage")::

    Sample ─▶ (the estimator) ─▶ PaperEstimate ─▶ FlightStep (commander/flight.py) ─▶ References ─▶ MonitorReport
        ─▶ LawOutput ─▶ RotorCommand ─▶ the 16 controls (the reply) ─▶ StepContext ─▶ StepRecord (record.py)

Named tuples: a frozen dataclass costs about 2 us to make, a named tuple a fraction of that, at 1 kHz. Angles
in rad and rates in rad/s in the paper's frame (roll ``phi``, pitch ``theta``, z up) unless named ``_ned``.
This module imports only ``protocols``: every stage may import it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from protocols.hil import SensorReading

#: The sample: one HIL_SENSOR in SI units (body FRD; ``fields_updated``: which readings are new). Declared once,
#: in ``protocols/hil.py``, where the simulator link's reader makes it; the step takes it as it comes.
Sample = SensorReading


class PaperEstimate(NamedTuple):
    """The estimate the laws use, in the paper's frame (``protocols.frames``), and the estimator's own."""

    roll: float  # phi
    pitch: float  # theta
    yaw: float  # psi
    p: float  # body rates, paper's frame
    q: float
    r: float
    vel: tuple  # (x, y, z) m/s, paper's frame (z up)
    z_up: float  # height above home, m
    gps_ok: bool  # the horizontal velocity is aided by GPS (the velocity hold acts only then)
    ned: Any  # the estimator's ``Estimate`` (NED / body FRD: attitude, quaternion, position, tilt std, aligned)


class FlightStep(NamedTuple):
    """The flight stage's decision for one step (``commander/flight.py``: the land detector and the flight mode)."""

    ref_height_m: float | None  # the height reference (None: the operator's, unchanged)
    level: bool  # fly level (landing): the attitude references are zero
    thrust_scale: float  # factor on the rotor speeds (1 in flight; down to 0 at touchdown)
    disarm: bool  # landed long enough after a flight, or armed on the ground too long: disarm now


class References(NamedTuple):
    """What the attitude law follows on this step: the operator's references, levelled by a landing, through
    the outer loops (``control/holds.py``: the velocity hold moves the attitude references, the height hold
    makes ``v_z``), and the flight stage's decision."""

    ref_roll: float  # rad, paper's frame
    ref_pitch: float
    v_z: float  # the vertical command (the mixer's units, m/s^2 of the decoupled double integrator)
    nav: FlightStep


class MonitorReport(NamedTuple):
    """What the in-flight failsafe monitors decided on one step (``commander/failsafe.py``): the messages of their
    changes, and whether the saturation monitor saw the law in a limit cycle (the step then halves the bound
    of K, ``control/gain_bound.py``, before the messages are said)."""

    said: tuple | list
    limit_cycle: bool = False


#: What the monitors report on a step where nothing changed (no message made at 1 kHz)
QUIET = MonitorReport((), False)

#: LawOutput.outcome: the law flew this step; it refused a non-finite estimate (the rotors hold the last
#: command); no law flies (disarmed, or idle on the ground: the rotors stop)
LAW_FLOWN, LAW_REFUSED, LAW_OFF = "flown", "refused", "off"


class LawOutput(NamedTuple):
    """The attitude law's output (``control/sac.py``, ``control/pid.py``: ``v = -K y_a`` per axis) and the
    height hold's ``v_z``, the three inputs of the mixer. K, ``y_a`` and the bound of K in force are the law's
    status, read into the step's record after the reply (the reply's answer may lower the bound)."""

    v_roll: float  # rad/s^2
    v_pitch: float
    v_z: float  # m/s^2
    outcome: str  # LAW_FLOWN, LAW_REFUSED or LAW_OFF


#: The law's output while no law flies (made once)
NO_LAW = LawOutput(0.0, 0.0, 0.0, LAW_OFF)


class RotorCommand(NamedTuple):
    """The rotor speeds sent (rad/s, fans 0..2: the mixer's ``delta_omega = D v`` over trim, then the failsafe
    output, the limit and a landing's cut) and the law's own before the failsafe output, which the saturation
    monitor judges on the next step."""

    cmd: tuple  # (w0, w1, w2) rad/s
    law_cmd: tuple | None  # the mixer's, of the last step a law flew (None: no law flew it)


#: The rotors stopped, no law flying (made once)
STOPPED = RotorCommand((0.0, 0.0, 0.0), None)


class StepContext(NamedTuple):
    """What a step leaves for its record, made after the reply (``record.make_record``)."""

    time_usec: int  # the sample's (sensor time)
    t_s: float  # since release; -1 before it
    est: PaperEstimate
    ref: References
    law: LawOutput
    cmd: tuple  # the rotor speeds sent (rad/s)
    compute_s: float  # the step's own time (wall clock)
    law_cmd: tuple | None = None  # the law's rotor speeds before the failsafes and limits (None: no law flew)
