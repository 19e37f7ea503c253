"""Local NED ⇄ geodetic conversion around an origin (the simulator's world origin = the autopilot's EKF origin).

Azimuthal-equidistant projection on a sphere, as PX4's ``map_projection`` does: exact enough (< 1 mm) for the
tens of metres a quadsil mission spans, and the same function on both sides of the link.
"""

import math
from typing import NamedTuple

EARTH_RADIUS_M = 6371000.0


class Origin(NamedTuple):
    lat_deg: float = 47.397742  # PX4 SITL's default home (Zurich), so QGC shows a familiar map
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0


def ned_to_geodetic(origin: Origin, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_amsl_m) of a local NED point."""
    lat0 = math.radians(origin.lat_deg)
    lon0 = math.radians(origin.lon_deg)
    x = north_m / EARTH_RADIUS_M
    y = east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return origin.lat_deg, origin.lon_deg, origin.alt_amsl_m - down_m
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon), origin.alt_amsl_m - down_m


def geodetic_to_ned(origin: Origin, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
    """Local NED (m) of a geodetic point; inverse of :func:`ned_to_geodetic`."""
    lat0 = math.radians(origin.lat_deg)
    lon0 = math.radians(origin.lon_deg)
    lat = math.radians(lat_deg)
    dlon = math.radians(lon_deg) - lon0
    cos_c = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * math.cos(dlon)
    cos_c = max(-1.0, min(1.0, cos_c))
    c = math.acos(cos_c)
    k = c / math.sin(c) if c > 1e-15 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon)) * EARTH_RADIUS_M
    east = k * math.cos(lat) * math.sin(dlon) * EARTH_RADIUS_M
    return north, east, origin.alt_amsl_m - alt_amsl_m
