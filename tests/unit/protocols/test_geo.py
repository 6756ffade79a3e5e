"""The one flat-earth projection both ends use (``protocols/geo.py``): the simulator's north/east to latitude and
longitude and the autopilot's way back are inverses, also through the wire's degE7 and the readers.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from protocols import hil
from protocols.geo import EARTH_RADIUS_M, geodetic_from_ne, ne_from_geodetic

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LAT0 = st.floats(-80.0, 80.0)
LON0 = st.floats(-179.0, 179.0)
NE = st.floats(-10_000.0, 10_000.0)


@SETTINGS
@given(LAT0, LON0, NE, NE)
def test_north_east_to_geodetic_and_back_is_the_same_point(lat0, lon0, north, east):
    lat, lon = geodetic_from_ne(lat0, lon0, north, east)
    n, e = ne_from_geodetic(lat0, lon0, lat, lon)
    assert n == pytest.approx(north, abs=1e-6) and e == pytest.approx(east, abs=1e-6)


@SETTINGS
@given(LAT0, LON0, NE, NE)
def test_through_the_wire_the_point_comes_back_to_the_resolution_of_deg_e7(lat0, lon0, north, east):
    lat, lon = geodetic_from_ne(lat0, lon0, north, east)
    mav = mavlink.MAVLink(None, 1, 220)
    msg = hil.hil_gps(0, lat, lon, 0.0, (0.0, 0.0, 0.0), hil.ClampCounter())
    fix = hil.read_gps(mavlink.MAVLink(None).decode(bytearray(msg.pack(mav))))
    n, e = ne_from_geodetic(lat0, lon0, fix.lat_deg, fix.lon_deg)
    step = math.radians(1e-7) * EARTH_RADIUS_M  # 1.1 cm: one degE7 of latitude
    assert abs(n - north) <= step and abs(e - east) <= step


def test_a_metre_north_and_east_is_a_metre_on_the_sphere():
    lat, lon = geodetic_from_ne(47.0, 8.0, 1.0, 1.0)
    assert (lat - 47.0) * math.pi / 180 * EARTH_RADIUS_M == pytest.approx(1.0)
    assert (lon - 8.0) * math.pi / 180 * EARTH_RADIUS_M * math.cos(math.radians(47.0)) == pytest.approx(1.0)
