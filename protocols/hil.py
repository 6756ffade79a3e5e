"""HIL message construction and reading: units and clamping of small integer fields, declared once.

Velocities in HIL_GPS / HIL_STATE(_QUATERNION) are int16 cm/s and overflow at 327.67 m/s; accelerations
are int16 milli-g. Values beyond range are clamped, and every clamp is counted in ``ClampCounter`` so the
simulator can report it (the float fields, which carry what the autopilot needs, are never clamped).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from protocols.channels import N_CONTROLS

INT16_MIN, INT16_MAX = -32768, 32767
UINT16_MAX = 65535
G0 = 9.80665


@dataclass
class ClampCounter:
    """How many integer fields had to be clamped (a 100 s fall passes 327 m/s)."""

    fields: int = 0
    messages: int = 0

    def int16(self, v: float) -> int:
        i = int(round(v)) if math.isfinite(v) else 0
        if i > INT16_MAX:
            self.fields += 1
            return INT16_MAX
        if i < INT16_MIN:
            self.fields += 1
            return INT16_MIN
        return i

    def uint16(self, v: float) -> int:
        i = int(round(v)) if math.isfinite(v) else 0
        if i > UINT16_MAX - 1:
            self.fields += 1
            return UINT16_MAX - 1
        return max(i, 0)


def hil_sensor(t_usec, acc, gyro, mag, abs_pressure_hpa, pressure_alt_m, temperature_c, fields, sensor_id=0):
    """HIL_SENSOR: acc m/s^2, gyro rad/s, mag gauss (body FRD), pressure hPa, altitude m, temperature degC."""
    return mavlink.MAVLink_hil_sensor_message(
        t_usec, acc[0], acc[1], acc[2], gyro[0], gyro[1], gyro[2], mag[0], mag[1], mag[2],
        abs_pressure_hpa, 0.0, pressure_alt_m, temperature_c, fields, sensor_id,
    )


def hil_gps(t_usec, lat_deg, lon_deg, alt_m, vel_ned, clamp: ClampCounter, eph_cm=30, epv_cm=50):
    vn, ve, vd = (v * 100.0 for v in vel_ned)
    ground = math.hypot(vn, ve)
    cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0 if ground > 1.0 else UINT16_MAX
    before = clamp.fields
    msg = mavlink.MAVLink_hil_gps_message(
        t_usec, 3, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), int(round(alt_m * 1000.0)),
        eph_cm, epv_cm, clamp.uint16(ground), clamp.int16(vn), clamp.int16(ve), clamp.int16(vd),
        int(cog) if cog != UINT16_MAX else UINT16_MAX, 10, 0, 0,
    )
    if clamp.fields != before:
        clamp.messages += 1
    return msg


def _ints(vel_ned, acc_frd, clamp: ClampCounter) -> tuple:
    """vx, vy, vz (cm/s) and xacc, yacc, zacc (milli-g), clamped to int16; clamps counted."""
    vals = (vel_ned[0] * 100.0, vel_ned[1] * 100.0, vel_ned[2] * 100.0,
            acc_frd[0] * (1000.0 / G0), acc_frd[1] * (1000.0 / G0), acc_frd[2] * (1000.0 / G0))
    if -32767.0 < min(vals) and max(vals) < 32767.0:
        return tuple(int(v) for v in vals)
    return tuple(clamp.int16(v) for v in vals)


def hil_state_quaternion(t_usec, quat_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd, clamp):
    before = clamp.fields
    vx, vy, vz, ax, ay, az = _ints(vel_ned, acc_frd, clamp)
    speed = clamp.uint16(math.sqrt(vel_ned[0] ** 2 + vel_ned[1] ** 2 + vel_ned[2] ** 2) * 100.0)
    msg = mavlink.MAVLink_hil_state_quaternion_message(
        t_usec, quat_ned, rates_frd[0], rates_frd[1], rates_frd[2],
        int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000.0), vx, vy, vz, speed, speed, ax, ay, az,
    )
    if clamp.fields != before:
        clamp.messages += 1
    return msg


def hil_state(t_usec, euler_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd, clamp):
    """HIL_STATE: its float Euler angles carry the unwrapped angles under the paper's kinematics."""
    before = clamp.fields
    vx, vy, vz, ax, ay, az = _ints(vel_ned, acc_frd, clamp)
    msg = mavlink.MAVLink_hil_state_message(
        t_usec, euler_ned[0], euler_ned[1], euler_ned[2], rates_frd[0], rates_frd[1], rates_frd[2],
        int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000.0), vx, vy, vz, ax, ay, az,
    )
    if clamp.fields != before:
        clamp.messages += 1
    return msg


def hil_actuator_controls(t_usec, controls, mode, flags):
    c = list(controls) + [0.0] * (N_CONTROLS - len(controls))
    return mavlink.MAVLink_hil_actuator_controls_message(t_usec, c, mode, flags)


def heartbeat(mav_type, autopilot, base_mode, custom_mode, system_status):
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, system_status, 3)


def controls_finite(controls) -> bool:
    for c in controls:
        if not math.isfinite(c):
            return False
    return True


# --- frames of the per-step messages, packed directly (same bytes as pymavlink's, a third of the cost) -----
_SENSOR = struct.Struct("<QfffffffffffffIB")
_ACTUATOR = struct.Struct("<QQ16fB")
_STATE = struct.Struct("<Qffffffiiihhhhhh")
_STATE_Q = struct.Struct("<Q4ffffiiihhhHHhhh")
_X_SENSOR = bytes((mavlink.MAVLink_hil_sensor_message.crc_extra,))
_X_ACTUATOR = bytes((mavlink.MAVLink_hil_actuator_controls_message.crc_extra,))
_X_STATE = bytes((mavlink.MAVLink_hil_state_message.crc_extra,))
_X_STATE_Q = bytes((mavlink.MAVLink_hil_state_quaternion_message.crc_extra,))


def hil_sensor_frame(link, t_usec, acc, gyro, mag, abs_pressure_hpa, pressure_alt_m, temperature_c, fields,
                     sensor_id=0) -> bytes:
    f = link.frame(107, _X_SENSOR, _SENSOR.pack(
        t_usec, acc[0], acc[1], acc[2], gyro[0], gyro[1], gyro[2], mag[0], mag[1], mag[2],
        abs_pressure_hpa, 0.0, pressure_alt_m, temperature_c, fields, sensor_id))
    if f is None:
        f = link.pack(hil_sensor(t_usec, acc, gyro, mag, abs_pressure_hpa, pressure_alt_m, temperature_c, fields,
                                 sensor_id))
    return f


def hil_actuator_controls_frame(link, t_usec, controls, mode, flags) -> bytes:
    c = list(controls) + [0.0] * (N_CONTROLS - len(controls))
    f = link.frame(93, _X_ACTUATOR, _ACTUATOR.pack(t_usec, flags, *c, mode))
    if f is None:
        f = link.pack(hil_actuator_controls(t_usec, c, mode, flags))
    return f


def hil_state_frame(link, t_usec, euler_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd, clamp):
    before = clamp.fields
    vx, vy, vz, ax, ay, az = _ints(vel_ned, acc_frd, clamp)
    if clamp.fields != before:
        clamp.messages += 1
    f = link.frame(90, _X_STATE, _STATE.pack(
        t_usec, euler_ned[0], euler_ned[1], euler_ned[2], rates_frd[0], rates_frd[1], rates_frd[2],
        int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000.0), vx, vy, vz, ax, ay, az))
    if f is None:
        f = link.pack(mavlink.MAVLink_hil_state_message(
            t_usec, euler_ned[0], euler_ned[1], euler_ned[2], rates_frd[0], rates_frd[1], rates_frd[2],
            int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000.0), vx, vy, vz, ax, ay, az))
    return f


def hil_state_quaternion_frame(link, t_usec, quat_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd,
                               clamp):
    before = clamp.fields
    vx, vy, vz, ax, ay, az = _ints(vel_ned, acc_frd, clamp)
    speed = clamp.uint16(math.sqrt(vel_ned[0] ** 2 + vel_ned[1] ** 2 + vel_ned[2] ** 2) * 100.0)
    if clamp.fields != before:
        clamp.messages += 1
    args = (t_usec, quat_ned[0], quat_ned[1], quat_ned[2], quat_ned[3], rates_frd[0], rates_frd[1], rates_frd[2],
            int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000.0), vx, vy, vz, speed, speed, ax, ay, az)
    f = link.frame(115, _X_STATE_Q, _STATE_Q.pack(*args))
    if f is None:
        f = link.pack(mavlink.MAVLink_hil_state_quaternion_message(
            args[0], list(args[1:5]), *args[5:]))
    return f
