"""What the MAVLink ground-station link sends about where the vehicle is: one builder per message.

Pure functions of the core's latest step (:class:`~autopilot.record.StepRecord`: the estimate's position and
velocity, home, the last GPS fix received, the land detector) and, for VFR_HUD, of the hover trim. Every
integer field is clamped to its wire type and a value that is not finite is sent as the message's "unknown"
(or 0 where it has none), so a diverging estimate never stops a stream. Units are MAVLink's: degE7, mm,
cm/s, cdeg in the integer messages; m, m/s, deg in the float ones.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.flight import thrust_ratio
from autopilot.links.mavlink_gcs.streams import to_float32
from protocols.geo import geodetic_from_ne
from protocols.kinds import FlightMode

M = mavlink

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
INT16_MIN, INT16_MAX = -(2**15), 2**15 - 1
UINT16_MAX = 65535
NAN = float("nan")


def clamp_int(x: float, lo: int, hi: int, unknown: int = 0) -> int:
    """``round(x)`` within ``lo .. hi``; ``unknown`` when x is not finite."""
    if not isinstance(x, (int, float)) or not math.isfinite(x):
        return unknown
    return max(lo, min(hi, int(round(x))))


def _i32(x: float) -> int:
    return clamp_int(x, INT32_MIN, INT32_MAX)


def _i16(x: float) -> int:
    return clamp_int(x, INT16_MIN, INT16_MAX)


def _finite(x: float, default: float = NAN) -> float:
    """x as a float32 carries it (clamped to its range); ``default`` when not finite."""
    return to_float32(float(x)) if isinstance(x, (int, float)) and math.isfinite(x) else default


def heading_deg(rec) -> float:
    """The estimate's heading (yaw NED), 0 .. 360 deg; NaN when not finite."""
    yaw = rec.attitude_ned[2]
    return math.degrees(yaw) % 360.0 if math.isfinite(yaw) else NAN


def geodetic(rec) -> tuple[float, float, float] | None:
    """(lat_deg, lon_deg, alt_m AMSL) of the estimate: home plus its local position; None without home."""
    if rec.home is None:
        return None
    lat0, lon0, alt0 = rec.home
    n, e, d = (_finite(v, 0.0) for v in rec.pos_ned)
    lat, lon = geodetic_from_ne(lat0, lon0, n, e)
    return lat, lon, alt0 - d


def global_position_int(rec, t_ms: int):
    """GLOBAL_POSITION_INT, or None before home is known (no global position to give)."""
    g = geodetic(rec)
    if g is None:
        return None
    vn, ve, vd = rec.vel_ned
    hdg = heading_deg(rec)
    return M.MAVLink_global_position_int_message(
        t_ms, _i32(g[0] * 1e7), _i32(g[1] * 1e7), _i32(g[2] * 1000.0), _i32(-rec.pos_ned[2] * 1000.0),
        _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0),
        UINT16_MAX if math.isnan(hdg) else clamp_int(hdg * 100.0, 0, 35999))


def local_position_ned(rec, t_ms: int):
    x, y, z = (_finite(v) for v in rec.pos_ned)
    vx, vy, vz = (_finite(v) for v in rec.vel_ned)
    return M.MAVLink_local_position_ned_message(t_ms, x, y, z, vx, vy, vz)


def gps_raw_int(rec):
    """GPS_RAW_INT of the last HIL_GPS received (3D fix), or NO_GPS before the first. The simulator's
    accuracy and satellite count are not passed on: sent as unknown."""
    if rec.gps is None:
        return M.MAVLink_gps_raw_int_message(max(0, rec.time_usec), M.GPS_FIX_TYPE_NO_GPS, 0, 0, 0,
                                             UINT16_MAX, UINT16_MAX, UINT16_MAX, UINT16_MAX, 255)
    lat, lon, alt, (vn, ve, _) = rec.gps
    ground = math.hypot(vn, ve) if math.isfinite(vn) and math.isfinite(ve) else NAN
    cog = math.degrees(math.atan2(ve, vn)) % 360.0 if ground > 0.01 else NAN
    return M.MAVLink_gps_raw_int_message(
        max(0, rec.time_usec), M.GPS_FIX_TYPE_3D_FIX, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
        UINT16_MAX, UINT16_MAX, clamp_int(ground * 100.0, 0, UINT16_MAX - 1, UINT16_MAX),
        UINT16_MAX if math.isnan(cog) else clamp_int(cog * 100.0, 0, 35999), 255)


def home_position(home, time_usec: int):
    """HOME_POSITION of home (the local frame's origin, so its local position is 0), or None before it is set."""
    if home is None:
        return None
    lat, lon, alt = home
    return M.MAVLink_home_position_message(_i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0), 0.0, 0.0, 0.0,
                                           [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, max(0, time_usec))


_UNDER_WAY = {FlightMode.TAKEOFF: M.MAV_LANDED_STATE_TAKEOFF, FlightMode.LAND: M.MAV_LANDED_STATE_LANDING}


def extended_sys_state(rec):
    """EXTENDED_SYS_STATE: the land detector's state (numbered as MAV_LANDED_STATE), and, in the air, a
    takeoff or a landing under way as PX4 reports them (TAKEOFF, LANDING); not a VTOL."""
    landed = int(rec.landed_state)
    if not 0 <= landed <= M.MAV_LANDED_STATE_LANDING:
        landed = M.MAV_LANDED_STATE_UNDEFINED
    elif landed == M.MAV_LANDED_STATE_IN_AIR and rec.flight_mode in _UNDER_WAY:
        landed = _UNDER_WAY[rec.flight_mode]
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)


def throttle_percent(cmd, trim) -> int:
    """VFR_HUD.throttle: 50 % at hover thrust (collective thrust over hover thrust x 50), 0 .. 100."""
    try:
        return clamp_int(50.0 * thrust_ratio(cmd, trim), 0, 100)
    except OverflowError:  # a command beyond any rotor's reach: full throttle
        return 100


def vfr_hud(rec, trim):
    """VFR_HUD: no airspeed sensor, so airspeed is the ground speed (still air); altitude AMSL (above home
    before home is known); climb up."""
    vn, ve, vd = (_finite(v, 0.0) for v in rec.vel_ned)
    g = geodetic(rec)
    alt = g[2] if g is not None else -_finite(rec.pos_ned[2], 0.0)
    hdg = heading_deg(rec)
    speed = math.hypot(vn, ve)
    speed = to_float32(speed) if math.isfinite(speed) else NAN
    return M.MAVLink_vfr_hud_message(speed, speed, 0 if math.isnan(hdg) else clamp_int(hdg, 0, 359),
                                     throttle_percent(rec.cmd, trim), to_float32(alt), -vd)


def altitude(rec, time_usec: int):
    """ALTITUDE: AMSL from the estimate (NaN before home), local and relative above home, monotonic the AMSL
    one (the local one before home); no terrain or range sensor (NaN)."""
    g = geodetic(rec)
    up = -_finite(rec.pos_ned[2])
    amsl = to_float32(g[2]) if g is not None else NAN
    return M.MAVLink_altitude_message(max(0, time_usec), up if math.isnan(amsl) else amsl, amsl, up, up, NAN, NAN)
