"""The messages of the simulator link, built and read in one place: units and clamping of small integer
fields, the identities in the HEARTBEATs, and the readers that turn what arrives into SI values.

Velocities in HIL_GPS / HIL_STATE(_QUATERNION) are int16 cm/s and overflow at 327.67 m/s; accelerations
are int16 milli-g. Values beyond range are clamped, and every clamp is counted in ``ClampCounter`` so the
simulator can report it (the float fields, which carry what the autopilot needs, are never clamped). The
readers (``read_*``) are the inverse of the builders: named tuples in SI units (s, deg, m, m/s, rad, V, A),
with None where a message says "not provided".
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from protocols.channels import N_CONTROLS, SENSOR_ALL
from protocols.frames import quat_to_euler

INT8_MAX = 127
INT16_MIN, INT16_MAX = -32768, 32767
UINT16_MAX = 65535
INT32_MAX = 2**31 - 1
G0 = 9.80665
# What one unit of an integer field is, in SI (the readers multiply by these: lat/lon degE7, altitudes mm,
# velocities cm/s; BATTERY_STATUS: mV, cA, mAh, hJ)
DEG_PER_DEG_E7 = 1e-7
M_PER_MM = 1e-3
M_PER_CM = 0.01
V_PER_MV = 1e-3
A_PER_CA = 0.01
AH_PER_MAH = 1e-3
J_PER_HJ = 100.0

# --- who is who on the simulator link (HEARTBEAT type, autopilot and state), by name -------------------------
AUTOPILOT_MAV_TYPE = mavlink.MAV_TYPE_TRICOPTER  # three fans
AUTOPILOT_MAV_AUTOPILOT = mavlink.MAV_AUTOPILOT_GENERIC
SIMULATOR_MAV_TYPE = mavlink.MAV_TYPE_GENERIC
SIMULATOR_MAV_AUTOPILOT = mavlink.MAV_AUTOPILOT_INVALID  # not a flight controller
MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version, as every MAVLink 1 and 2 sender sets it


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


_MG_PER_M_S2 = 1000.0 / G0


def _ints(vel_ned, acc_frd, clamp: ClampCounter) -> tuple:
    """vx, vy, vz (cm/s) and xacc, yacc, zacc (milli-g), clamped to int16; clamps counted.

    Made at every step (twice under the paper's kinematics), so written out: chained comparisons and no
    generator, which cost a fraction of ``min``, ``max`` and ``tuple(...)`` over the six values."""
    vx, vy, vz = vel_ned[0] * 100.0, vel_ned[1] * 100.0, vel_ned[2] * 100.0
    ax, ay, az = acc_frd[0] * _MG_PER_M_S2, acc_frd[1] * _MG_PER_M_S2, acc_frd[2] * _MG_PER_M_S2
    if (-32767.0 < vx < 32767.0 and -32767.0 < vy < 32767.0 and -32767.0 < vz < 32767.0
            and -32767.0 < ax < 32767.0 and -32767.0 < ay < 32767.0 and -32767.0 < az < 32767.0):
        return int(vx), int(vy), int(vz), int(ax), int(ay), int(az)
    i16 = clamp.int16
    return i16(vx), i16(vy), i16(vz), i16(ax), i16(ay), i16(az)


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
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, system_status,
                                             MAVLINK_VERSION)


def simulator_heartbeat(custom_mode: int):
    """The simulator's HEARTBEAT: a generic component, not an autopilot, active; ``custom_mode`` carries the
    phase and the session (``protocols.channels.sim_mode``)."""
    return heartbeat(SIMULATOR_MAV_TYPE, SIMULATOR_MAV_AUTOPILOT, 0, custom_mode, mavlink.MAV_STATE_ACTIVE)


def autopilot_heartbeat(base_mode: int, armed: bool):
    """The autopilot's HEARTBEAT on the simulator link: a tricopter with a generic autopilot, active when armed
    and in standby otherwise."""
    state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return heartbeat(AUTOPILOT_MAV_TYPE, AUTOPILOT_MAV_AUTOPILOT, base_mode, 0, state)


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
    if f is None:  # the clamps were counted above
        f = link.pack(hil_state(t_usec, euler_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd,
                                ClampCounter()))
    return f


def hil_state_quaternion_frame(link, t_usec, quat_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd,
                               clamp):
    before = clamp.fields
    vx, vy, vz, ax, ay, az = _ints(vel_ned, acc_frd, clamp)
    speed = math.sqrt(vel_ned[0] ** 2 + vel_ned[1] ** 2 + vel_ned[2] ** 2) * 100.0
    # in range (and so finite), what clamp.uint16 makes of it without its checks; else clamp.uint16's
    speed = round(speed) if speed < UINT16_MAX - 1 else clamp.uint16(speed)
    if clamp.fields != before:
        clamp.messages += 1
    f = link.frame(115, _X_STATE_Q, _STATE_Q.pack(
        t_usec, quat_ned[0], quat_ned[1], quat_ned[2], quat_ned[3], rates_frd[0], rates_frd[1], rates_frd[2],
        int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000.0), vx, vy, vz, speed, speed, ax, ay, az))
    if f is None:  # the clamps were counted above
        f = link.pack(hil_state_quaternion(t_usec, quat_ned, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, acc_frd,
                                           ClampCounter()))
    return f


# --- BATTERY_STATUS (simulator -> autopilot, and the autopilot's to its ground station) ---------------------
def battery_status(voltage_v: float, current_a: float | None, consumed_ah: float | None, energy_j: float | None,
                   remaining: float | None, clamp: ClampCounter, *, empty: bool = False,
                   charge_state: int | None = None):
    """BATTERY_STATUS of one pack (id 0, the vehicle's whole supply, LiPo, temperature unknown).

    The pack's voltage goes in cell 0 and the other cells are UINT16_MAX, as the message asks of a battery
    whose cells are not measured one by one (a simulated pack is not), spilling into cell 1 above 65.534 V.
    ``remaining`` is a fraction (0 .. 1) sent as a whole percent; None (and a current, a charge or an energy
    of None) is sent as the message's -1, "not provided". ``charge_state`` is the judgement of whoever sends it
    (MAV_BATTERY_CHARGE_STATE); without one, OK, or FAILED with a deep-discharge fault when ``empty``.
    """
    before = clamp.fields
    mv = int(round(voltage_v / V_PER_MV)) if math.isfinite(voltage_v) else 0
    cells = [UINT16_MAX] * 10
    cells[0] = max(0, min(mv, UINT16_MAX - 1))  # not a clamp: what is beyond goes on in cell 1
    if mv > UINT16_MAX - 1:
        cells[1] = clamp.uint16(mv - (UINT16_MAX - 1))
    current = -1 if current_a is None else max(0, clamp.int16(current_a / A_PER_CA))  # -1 means "not measured"
    consumed = -1 if consumed_ah is None else _int32(consumed_ah / AH_PER_MAH, clamp)
    energy = -1 if energy_j is None else _int32(energy_j / J_PER_HJ, clamp)
    pct = -1 if remaining is None else min(100, max(0, int(round(remaining * 100.0))))
    if charge_state is None:
        charge_state = mavlink.MAV_BATTERY_CHARGE_STATE_FAILED if empty else mavlink.MAV_BATTERY_CHARGE_STATE_OK
    fault = mavlink.MAV_BATTERY_FAULT_DEEP_DISCHARGE if empty else 0
    if clamp.fields != before:
        clamp.messages += 1
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX, cells, current, consumed,
        energy, pct, 0, charge_state, [0, 0, 0, 0], mavlink.MAV_BATTERY_MODE_UNKNOWN, fault)


def _int32(v: float, clamp: ClampCounter) -> int:
    i = int(round(v)) if math.isfinite(v) else 0
    if i > INT32_MAX - 1:
        clamp.fields += 1
        return INT32_MAX - 1
    return max(i, 0)


# --- readers: what arrives, in SI units ----------------------------------------------------------------------
class SensorReading(NamedTuple):
    """A HIL_SENSOR: time (us, the simulation clock), body FRD gyro (rad/s), accel (m/s^2), mag (gauss),
    pressure altitude (m), which of them are new (``fields_updated``, the ``channels.SENSOR_*`` bits: a sensor
    that dropped out repeats its last reading with its bits cleared), absolute pressure (hPa) and temperature
    (degC). The autopilot's step takes it as it is (``autopilot.messages.Sample``): what the estimator uses
    first, in the order it takes them (``update_imu(t, gyro, accel, mag, baro_alt)``)."""

    time_usec: int
    gyro: tuple
    accel: tuple
    mag: tuple
    pressure_alt_m: float
    fields_updated: int = SENSOR_ALL
    abs_pressure_hpa: float = math.nan
    temperature_c: float = math.nan


class GpsFix(NamedTuple):
    """A HIL_GPS fix: time (s), latitude and longitude (deg), altitude AMSL (m), NED velocity (m/s)."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: tuple


class TruthState(NamedTuple):
    """The simulator's truth (HIL_STATE or HIL_STATE_QUATERNION): time (s), attitude (roll, pitch, yaw rad,
    NED), body rates (rad/s, FRD), position (lat deg, lon deg, alt m AMSL), NED velocity (m/s)."""

    time_s: float
    euler_ned: tuple
    rates_frd: tuple
    geodetic: tuple
    vel_ned: tuple


class BatteryReading(NamedTuple):
    """A BATTERY_STATUS: the pack's voltage (V, the sum of its cells), current (A), charge drawn (Ah), energy
    drawn (J), remaining charge (a fraction, 0 .. 1), MAV_BATTERY_CHARGE_STATE; None where not provided."""

    voltage_v: float | None
    current_a: float | None
    consumed_ah: float | None
    energy_j: float | None
    remaining: float | None
    charge_state: int


def read_sensor(m) -> SensorReading:
    return SensorReading(m.time_usec, (m.xgyro, m.ygyro, m.zgyro), (m.xacc, m.yacc, m.zacc),
                         (m.xmag, m.ymag, m.zmag), m.pressure_alt, m.fields_updated, m.abs_pressure, m.temperature)


def read_gps(m) -> GpsFix:
    return GpsFix(m.time_usec * 1e-6, m.lat * DEG_PER_DEG_E7, m.lon * DEG_PER_DEG_E7, m.alt * M_PER_MM,
                  (m.vn * M_PER_CM, m.ve * M_PER_CM, m.vd * M_PER_CM))


def read_state(m) -> TruthState:
    """HIL_STATE, whose float Euler angles carry the unwrapped angles under the paper's kinematics."""
    return TruthState(m.time_usec * 1e-6, (m.roll, m.pitch, m.yaw), (m.rollspeed, m.pitchspeed, m.yawspeed),
                      (m.lat * DEG_PER_DEG_E7, m.lon * DEG_PER_DEG_E7, m.alt * M_PER_MM),
                      (m.vx * M_PER_CM, m.vy * M_PER_CM, m.vz * M_PER_CM))


def read_state_quaternion(m) -> TruthState:
    """HIL_STATE_QUATERNION, its attitude as ZYX Euler angles (NED)."""
    return TruthState(m.time_usec * 1e-6, quat_to_euler(*m.attitude_quaternion),
                      (m.rollspeed, m.pitchspeed, m.yawspeed),
                      (m.lat * DEG_PER_DEG_E7, m.lon * DEG_PER_DEG_E7, m.alt * M_PER_MM),
                      (m.vx * M_PER_CM, m.vy * M_PER_CM, m.vz * M_PER_CM))


def read_battery(m) -> BatteryReading:
    """BATTERY_STATUS: the voltage is the sum of the cells up to the first UINT16_MAX (then of ``voltages_ext``
    up to the first 0), as the message defines them; None when no cell is given."""
    mv, n = 0, 0
    for c in m.voltages:
        if c == UINT16_MAX:
            break
        mv, n = mv + c, n + 1
    else:
        for c in getattr(m, "voltages_ext", ()) or ():
            if c == 0:
                break
            mv, n = mv + c, n + 1
    return BatteryReading(mv * V_PER_MV if n else None,
                          None if m.current_battery == -1 else m.current_battery * A_PER_CA,
                          None if m.current_consumed == -1 else m.current_consumed * AH_PER_MAH,
                          None if m.energy_consumed == -1 else m.energy_consumed * J_PER_HJ,
                          None if m.battery_remaining == -1 else m.battery_remaining / 100.0,
                          int(getattr(m, "charge_state", 0)))
