"""The flat-earth projection both ends share: a local north/east offset (m) to and from latitude and
longitude (deg) about a reference point, on a sphere of the WGS-84 equatorial radius. Good to well under a
metre within a few kilometres of the reference, which is all a SITL flight needs."""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0


def geodetic_from_ne(lat0_deg: float, lon0_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude and longitude (deg) of the point ``north_m``, ``east_m`` from the reference."""
    lat = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon


def ne_from_geodetic(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """North and east (m) of ``lat_deg``, ``lon_deg`` from the reference (the inverse of the above)."""
    north = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north, east
