"""The HIL_ACTUATOR_CONTROLS channel map and the simulator's phase signalling, declared once.

Fan channels carry ``omega_cmd / OMEGA_SCALE_RAD_S`` as any finite float (a documented departure from
MAVLink's usual -1..1: the paper's unmodeled case needs commands of several times Omega to pass the
rotor lag, so nothing on the wire may clamp them). Tilt channels carry ``tilt_rad / TILT_SCALE_RAD``.
"""

from __future__ import annotations

import math

N_CONTROLS = 16
FAN_CHANNELS = (0, 1, 2)  # fan 0 (front), fan 1, fan 2 (rear pair, tiltable)
TILT_CHANNELS = (3, 4)  # tilt of fan 1 and fan 2
OMEGA_SCALE_RAD_S = 10.0  # the paper's Omega: a fan channel of 1.0 means 10 rad/s
TILT_SCALE_RAD = math.pi / 2  # a tilt channel of 1.0 means 90 degrees
TILTS_HELD_RAD = (0.0, 0.0)  # the tilts of fans 1 and 2 that rotor_controls commands: the paper's law holds them

# HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG bits as PX4 sets them.
MODE_FLAG_SAFETY_ARMED = 128
MODE_FLAG_HIL_ENABLED = 32
# HIL_ACTUATOR_CONTROLS.flags
FLAG_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP

# The simulator's HEARTBEAT (component SIMULATOR_COMPONENT_ID) carries its phase in custom_mode.
# It is sent at 1 Hz and, at a phase change, in the same datagram as (before) the first HIL_SENSOR
# of the new phase, so the autopilot knows the exact step of release.
PHASE_WAITING = 0  # no autopilot yet
PHASE_HOLD = 1  # vehicle held at its initial attitude; sensors are real; estimator aligns
PHASE_FLIGHT = 2  # released: t = 0 of the run is the first HIL_SENSOR in this phase
PHASE_FINISHED = 3  # the run reached its duration
PHASE_NAMES = {PHASE_WAITING: "waiting", PHASE_HOLD: "hold", PHASE_FLIGHT: "flight", PHASE_FINISHED: "finished"}

# Attitude setpoints beyond this are refused (roll and pitch, the paper's frame)
SETPOINT_MAX_TILT_RAD = 0.8

# HIL_SENSOR.fields_updated bits (common.xml HIL_SENSOR_UPDATED_FLAGS)
SENSOR_ACCEL = 0b111
SENSOR_GYRO = 0b111 << 3
SENSOR_MAG = 0b111 << 6
SENSOR_ABS_PRESSURE = 1 << 9
SENSOR_DIFF_PRESSURE = 1 << 10
SENSOR_PRESSURE_ALT = 1 << 11
SENSOR_TEMPERATURE = 1 << 12
SENSOR_RESET = 1 << 31
SENSOR_ALL = (
    SENSOR_ACCEL | SENSOR_GYRO | SENSOR_MAG | SENSOR_ABS_PRESSURE | SENSOR_DIFF_PRESSURE
    | SENSOR_PRESSURE_ALT | SENSOR_TEMPERATURE
)


def fan_channel(omega_cmd_rad_s: float) -> float:
    return omega_cmd_rad_s / OMEGA_SCALE_RAD_S


def fan_command(channel_value: float) -> float:
    return channel_value * OMEGA_SCALE_RAD_S


def rotor_controls(cmd: tuple[float, float, float]) -> list[float]:
    """The 16 HIL_ACTUATOR_CONTROLS channels of three rotor speed commands (rad/s); tilts and the rest 0."""
    controls = [0.0] * N_CONTROLS
    controls[FAN_CHANNELS[0]] = fan_channel(cmd[0])
    controls[FAN_CHANNELS[1]] = fan_channel(cmd[1])
    controls[FAN_CHANNELS[2]] = fan_channel(cmd[2])
    return controls  # the tilt channels TILT_CHANNELS stay 0: TILTS_HELD_RAD


def tilt_commands(controls) -> tuple[float, float]:
    """The tilts (rad) of fans 1 and 2 that HIL_ACTUATOR_CONTROLS channels ``controls`` command."""
    return controls[TILT_CHANNELS[0]] * TILT_SCALE_RAD, controls[TILT_CHANNELS[1]] * TILT_SCALE_RAD


# The simulator's session: a new simulator process (a new time base) draws a new id, and every HEARTBEAT of
# its component carries it in custom_mode above the phase (bits 0-7 phase, bits 8-31 session). The autopilot
# starts a new session only on a new id, never because sensor time went back (a late datagram does that).
# Session 0 is a simulator that does not say (its time going back is then stale data, not a new session).
SESSION_SHIFT = 8
SESSION_MAX = (1 << 24) - 1
PHASE_MASK = 0xFF


def sim_mode(phase: int, session: int) -> int:
    """custom_mode of the simulator's HEARTBEAT: the phase in bits 0-7, the session id in bits 8-31."""
    return (phase & PHASE_MASK) | ((session & SESSION_MAX) << SESSION_SHIFT)


def split_sim_mode(custom_mode: int) -> tuple[int, int]:
    """(phase, session) of the simulator's HEARTBEAT custom_mode."""
    return custom_mode & PHASE_MASK, (custom_mode >> SESSION_SHIFT) & SESSION_MAX
