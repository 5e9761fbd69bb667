"""Where the SITL's NED frame sits on the earth: its geodetic origin and the flat-earth conversion's radius.

The plant reports position as latitude / longitude (degE7) about ORIGIN (PX4's SITL home, Zurich) on a
sphere of the WGS-84 equatorial radius: good to centimetres over the few kilometres a maneuver covers. The
ground station converts back with the same radius.
"""

from __future__ import annotations

import math

ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
EARTH_RADIUS_M = 6378137.0


def north_east_m(lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """The NED frame's north and east (m) of a latitude and longitude: the inverse of the plant's conversion
    (a flat earth about ORIGIN, sitl_plant.server.simulation), so a position goes there and back unchanged."""
    north = math.radians(lat_deg - ORIGIN_LAT_DEG) * EARTH_RADIUS_M
    east = math.radians(lon_deg - ORIGIN_LON_DEG) * EARTH_RADIUS_M * math.cos(math.radians(ORIGIN_LAT_DEG))
    return north, east
