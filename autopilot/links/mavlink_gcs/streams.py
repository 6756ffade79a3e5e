"""What the MAVLink ground-station link sends: one builder per message.

Pure functions of the core's status (:class:`~autopilot.record.CoreStatus`) or of its latest step
(:class:`~autopilot.record.StepRecord`, frozen), and of the link's own counters, so they can be tested
without sockets.
"""

from __future__ import annotations

import math
import struct
from importlib import metadata

from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.battery import GROUNDING
from autopilot.links.mavlink_gcs.modes import custom_mode
from protocols import channels as ch
from protocols import hil
from protocols.frames import euler_to_quat
from protocols.kinds import BatteryLevel, EstimatorMode, FlightMode

M = mavlink

# --- identity ---------------------------------------------------------------------------------------
MAV_TYPE = hil.AUTOPILOT_MAV_TYPE  # three fans; the same on both links
MAV_AUTOPILOT = hil.AUTOPILOT_MAV_AUTOPILOT
#: Every parameter travels as MAV_PARAM_TYPE_REAL32, the integer ones as whole floats (a float32 holds every
#: integer up to 2**24 exactly): the one encoding every client decodes alike, whatever autopilot it takes
#: the vehicle for. PARAM_ENCODE_C_CAST stays declared: for a float it is the same bytes as bytewise, and
#: a PARAM_SET of an integer type is read right C-cast (and bytewise too: autopilot/links/mavlink_gcs/params.py).
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT  # the deprecated name of the same encoding, for older tools
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
FIRMWARE_VERSION_TYPE_DEV = 0

# --- PWM display mapping of the rotor outputs ---------------------------------------------------------
PWM_MIN, PWM_MAX, PWM_MID = 1000, 2000, 1500

# custom_mode of HEARTBEAT: PX4's layout of the vehicle's mode, the phase in bits 8-15 (modes.py says why)

INT32_MAX = 2**31 - 1
FLOAT32_MAX = 3.4028234663852886e38


def software_version() -> int:
    """flight_sw_version of AUTOPILOT_VERSION: major<<24 | minor<<16 | patch<<8 | FIRMWARE_VERSION_TYPE."""
    try:
        text = metadata.version("vtav-sitl")
    except metadata.PackageNotFoundError:
        text = "0.0.0"
    parts = []
    for piece in text.split(".")[:3]:
        digits = "".join(c for c in piece if c.isdigit())
        parts.append(min(int(digits or 0), 255))
    while len(parts) < 3:
        parts.append(0)
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | FIRMWARE_VERSION_TYPE_DEV


# --- float32 helpers -----------------------------------------------------------------------------------
def to_float32(x: float) -> float:
    """The value a float field carries on the wire (clamped to the float32 range)."""
    if math.isnan(x):
        return x
    x = max(-FLOAT32_MAX, min(FLOAT32_MAX, x)) if math.isfinite(x) else x
    return struct.unpack("<f", struct.pack("<f", x))[0]


def from_wire_float(x: float) -> float:
    """The shortest decimal that is this float32 (0.1f -> 0.1, not 0.10000000149011612).

    A PARAM_SET of 0.1 arrives as the float32 nearest 0.1; storing its shortest decimal keeps the
    parameter file and the logs as the user typed them, and echoes back the very same float32.
    """
    if not math.isfinite(x):
        return x
    target = to_float32(x)
    for digits in range(1, 10):
        cand = float(f"{target:.{digits}g}")
        if to_float32(cand) == target:
            return cand
    return target


# --- helpers -------------------------------------------------------------------------------------------
def time_boot_ms(elapsed_s: float) -> int:
    return int(elapsed_s * 1000.0) & 0xFFFFFFFF


def u16(x: float) -> int:
    return max(0, min(65535, int(x)))


def fan_pwm(omega_rad_s: float) -> int:
    """A fan command for display: omega/Omega clamped to 0..1 mapped to 1000..2000 us (Omega = 10 rad/s)."""
    if not math.isfinite(omega_rad_s):
        return PWM_MIN
    u = max(0.0, min(1.0, omega_rad_s / ch.OMEGA_SCALE_RAD_S))
    return int(round(PWM_MIN + (PWM_MAX - PWM_MIN) * u))


def tilt_pwm(tilt_rad: float) -> int:
    """A tilt command for display: tilt/(pi/2) clamped to -1..1 mapped to 1000..2000 us (1500 = 0 rad)."""
    u = max(-1.0, min(1.0, tilt_rad / ch.TILT_SCALE_RAD)) if math.isfinite(tilt_rad) else 0.0
    return int(round(PWM_MID + (PWM_MAX - PWM_MID) * u))


def base_mode(st, offboard: bool = False) -> int:
    """Custom mode and stabilised always; guided in offboard, auto during a takeoff or landing; armed."""
    mode = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if st.flight_mode in (FlightMode.TAKEOFF, FlightMode.LAND):
        mode |= M.MAV_MODE_FLAG_AUTO_ENABLED
    elif offboard:
        mode |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if st.armed:
        mode |= M.MAV_MODE_FLAG_SAFETY_ARMED
    return mode


def system_status(st) -> int:
    """BOOT before the first sensor sample; CRITICAL while a failsafe is on; ACTIVE armed; else STANDBY."""
    if st.sensor_count == 0:
        return M.MAV_STATE_BOOT
    if st.failsafe:
        return M.MAV_STATE_CRITICAL
    return M.MAV_STATE_ACTIVE if st.armed else M.MAV_STATE_STANDBY


# --- builders: of the core's status (st, a CoreStatus) or of its latest step (rec, a StepRecord) --------
def heartbeat(st, offboard: bool = False):
    return M.MAVLink_heartbeat_message(MAV_TYPE, MAV_AUTOPILOT, base_mode(st, offboard),
                                       custom_mode(st, offboard), system_status(st), 3)


S = M  # short alias for the sensor bits
_SENSORS = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
_CONTROL = (S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
_PRESENT = (_SENSORS | S.MAV_SYS_STATUS_SENSOR_GPS | _CONTROL | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S.MAV_SYS_STATUS_PREARM_CHECK)
_BATTERY = S.MAV_SYS_STATUS_SENSOR_BATTERY
#: BATTERY_STATUS.charge_state of each battery level: the autopilot's judgement (BAT_LOW_THR, BAT_CRIT_THR)
CHARGE_STATE = {BatteryLevel.UNKNOWN: M.MAV_BATTERY_CHARGE_STATE_UNDEFINED,
                BatteryLevel.OK: M.MAV_BATTERY_CHARGE_STATE_OK, BatteryLevel.LOW: M.MAV_BATTERY_CHARGE_STATE_LOW,
                BatteryLevel.CRITICAL: M.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                BatteryLevel.EMPTY: M.MAV_BATTERY_CHARGE_STATE_FAILED}


def battery_fields(bat) -> tuple[int, int, int]:
    """SYS_STATUS's ``voltage_battery`` (mV), ``current_battery`` (cA) and ``battery_remaining`` (%) of a
    :class:`~autopilot.commander.battery.BatteryRecord`; "not sent" (65535, -1, -1) where it says nothing."""
    v, a, r = bat.battery_v, bat.battery_a, bat.battery_remaining
    mv = 65535 if v is None or not math.isfinite(v) else max(0, min(65534, int(round(v * 1000.0))))
    ca = -1 if a is None or not math.isfinite(a) else max(0, min(32767, int(round(a * 100.0))))
    pct = -1 if r is None or not math.isfinite(r) else max(0, min(100, int(round(r * 100.0))))
    return mv, ca, pct


def sys_status(st, loop, link_stats) -> object:
    """Sensors/controls present-enabled-healthy, loop load, the battery, and the counters a GCS shows as link
    quality.

    The battery (voltage mV, current cA, remaining %) is the last BATTERY_STATUS of the pack, "not sent"
    (65535, -1, -1) before the first; its sensor bit is present and enabled once the pack has reported, and
    healthy while it is not critical. ``errors_comm``/``drop_rate_comm``: frames refused on this GCS link
    (bad CRC, malformed, unsigned, ...); ``errors_count1``: late control-loop samples; ``errors_count2``:
    failsafe trips; ``errors_count3``: frames refused on the simulator link. All saturate at 65535.
    """
    bat = st.battery
    reported = bat.battery_v is not None
    present = _PRESENT | (_BATTERY if reported else 0)
    enabled = _SENSORS | S.MAV_SYS_STATUS_SENSOR_GPS | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_PREARM_CHECK
    if reported:
        enabled |= _BATTERY
    if st.armed:
        enabled |= _CONTROL
        if st.height_hold:
            enabled |= S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        if st.velocity_hold:
            enabled |= S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    health = S.MAV_SYS_STATUS_GEOFENCE  # there is no fence, so it is never breached (MAVProxy reads this bit)
    if st.sensor_count > 0 and not st.sensor_timeout:
        health |= _SENSORS
    if st.gps_count > 0 or st.estimator == EstimatorMode.TRUTH:
        health |= S.MAV_SYS_STATUS_SENSOR_GPS
    if st.aligned and not st.estimator_fault:
        health |= S.MAV_SYS_STATUS_AHRS
    if not st.attitude_fault:
        health |= (S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
    if not st.failsafe:
        health |= S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    if st.prearm_failure is None:
        health |= S.MAV_SYS_STATUS_PREARM_CHECK
    if reported and bat.battery_level not in GROUNDING:
        health |= _BATTERY
    snap = loop.stats.snapshot() if loop is not None else {}
    period_us = 1e6 / st.rate_hz
    load = u16(min(1000.0, 1000.0 * snap.get("compute_mean_us", 0.0) / period_us))
    good = link_stats.messages_in
    bad = link_stats.dropped + link_stats.extra.get("rate_limited", 0)
    drop = u16(10000.0 * bad / (good + bad)) if good + bad else 0
    sim_dropped = loop.link.stats.dropped if loop is not None and hasattr(loop, "link") else 0
    mv, ca, pct = battery_fields(bat)
    return M.MAVLink_sys_status_message(
        present, enabled, health, load, mv, ca, pct, min(drop, 10000), u16(bad),
        u16(snap.get("late_samples", 0)), u16(st.failsafe_trips), u16(sim_dropped), 0)


def battery_status(rec):
    """BATTERY_STATUS of the pack as the autopilot has it (a :class:`~autopilot.commander.battery.BatteryRecord`): the
    values of its last report, and the autopilot's own judgement in ``charge_state`` (low, critical under
    BAT_LOW_THR, BAT_CRIT_THR). None before the pack has reported (nothing to send)."""
    if rec.battery_v is None:
        return None
    wh = rec.battery_used_wh
    return hil.battery_status(rec.battery_v, rec.battery_a, rec.battery_used_ah, None if wh is None else wh * 3600.0,
                              rec.battery_remaining, hil.ClampCounter(), empty=rec.battery_level == BatteryLevel.EMPTY,
                              charge_state=CHARGE_STATE[rec.battery_level])


def attitude(rec, t_boot_ms: int):
    (roll, pitch, yaw), (p, q, r) = rec.attitude_ned, rec.rates_frd  # NED / FRD, as MAVLink requires
    return M.MAVLink_attitude_message(t_boot_ms, roll, pitch, yaw, p, q, r)


def attitude_quaternion(rec, t_boot_ms: int):
    w, x, y, z = rec.quaternion_ned  # body FRD -> world NED
    p, q, r = rec.rates_frd
    return M.MAVLink_attitude_quaternion_message(t_boot_ms, w, x, y, z, p, q, r, [1.0, 0.0, 0.0, 0.0])


def attitude_target(rec, t_boot_ms: int):
    """The operator's attitude reference (roll; pitch back in NED), at the estimated yaw."""
    q = euler_to_quat(rec.ref_roll, -rec.ref_pitch, rec.attitude_ned[2])
    ignore = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
              | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
              | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
              | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    return M.MAVLink_attitude_target_message(t_boot_ms, ignore, list(q), 0.0, 0.0, 0.0, 0.0)


def servo_output_raw(rec, t_usec: int):
    """Fans on servo1..3 (omega/Omega clamped to 1000..2000 us), tilts on servo4..5 (1500 = 0 rad)."""
    c = rec.cmd
    return M.MAVLink_servo_output_raw_message(
        t_usec & 0xFFFFFFFF, 0, fan_pwm(c[0]), fan_pwm(c[1]), fan_pwm(c[2]), tilt_pwm(0.0), tilt_pwm(0.0),
        0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def actuator_output_status(rec, t_usec: int):
    """The three fan commands in rad/s, unclamped (what the controller asked for)."""
    c = rec.cmd
    values = [float(c[0]), float(c[1]), float(c[2])] + [0.0] * 29
    return M.MAVLink_actuator_output_status_message(t_usec, 0b111, values)


def autopilot_version(system_id: int):
    uid = (0x56544156 << 32) | system_id  # 'VTAV' and the system id
    return M.MAVLink_autopilot_version_message(
        CAPABILITIES, software_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)


def param_value(entry, index: int, count: int):
    """PARAM_VALUE: every parameter as MAV_PARAM_TYPE_REAL32, an ``int`` one as its whole value (1 -> 1.0).

    Integer types would be decoded differently by each client for a generic autopilot (MAVSDK bytewise,
    MAVProxy C-cast, QGroundControl bytewise), so none is sent; a float reads the same in all of them.
    """
    d, value = entry
    wire = to_float32(float(value))
    return M.MAVLink_param_value_message(d.name.encode("ascii"), wire, M.MAV_PARAM_TYPE_REAL32, count, index)


def param_error(target_system: int, target_component: int, name: str, index: int, error: int):
    """PARAM_ERROR (345) to the client whose request was refused: the parameter as it asked for it (its
    name with ``index`` -1, or the index it gave with an empty name) and the MAV_PARAM_ERROR code."""
    raw = name.encode("ascii", errors="replace")[:16]
    return M.MAVLink_param_error_message(target_system, target_component, raw, max(-32768, min(32767, index)),
                                         error & 0xFF)


def ping_reply(request):
    """The answer to a PING request (target_system 0): its ``time_usec`` and ``seq``, to its sender."""
    return M.MAVLink_ping_message(request.time_usec, request.seq, request.get_srcSystem(),
                                  request.get_srcComponent())


def statustext(severity: int, text: str, chunk_id: int = 0) -> list:
    """STATUSTEXT, split into 50-character chunks (MAVLink 2 ``id``/``chunk_seq``) when longer."""
    raw = text.encode("ascii", errors="replace")[:200]
    if len(raw) <= 50:
        return [M.MAVLink_statustext_message(severity, raw, 0, 0)]
    chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
    if len(chunks[-1]) == 50:
        chunks.append(b"")  # a shorter (here empty) chunk ends the text
    return [M.MAVLink_statustext_message(severity, c, chunk_id, i) for i, c in enumerate(chunks)]


def message_interval(message_id: int, interval_us: int):
    return M.MAVLink_message_interval_message(message_id, max(-1, min(INT32_MAX, interval_us)))


# MAVFTP: the link answers every request with a NAK so FTP clients (MAVProxy tries @PARAM/param.pck)
# fall back to the parameter protocol at once instead of after their timeouts.
FTP_OP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7


def ftp_nak(request, system_id_of_requester: int, component_of_requester: int):
    payload = bytes(request.payload)
    if len(payload) < 12:
        return None
    seq, session, opcode = struct.unpack("<HBB", payload[:4])
    head = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
    body = head + bytes([FTP_ERR_UNKNOWN_COMMAND])
    body = body + bytes(251 - len(body))
    return M.MAVLink_file_transfer_protocol_message(0, system_id_of_requester, component_of_requester, body)
