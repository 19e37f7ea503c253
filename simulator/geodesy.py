"""Geodesy and rounding for jitted code, bit for bit what the Python path computes.

:func:`ned_to_geodetic` is :func:`quadsil_common.geo.ned_to_geodetic` (azimuthal-equidistant projection on a
sphere) with the same operations in the same order, and :func:`hypot` is CPython's ``math.hypot`` (not libm's,
which differs in the last bit for ~0.5 % of inputs), so that jitted HIL_STATE_QUATERNION and HIL_GPS positions
equal the Python ones to the last degE7.
"""

import math

import numpy as np

from quadsil_common.geo import EARTH_RADIUS_M
from simulator._jit import jit

_RAD_PER_DEG = math.pi / 180.0  # math.radians / math.degrees multiply by these (CPython's mathmodule.c)
_DEG_PER_RAD = 180.0 / math.pi


@jit
def round_clamp(v, lo, hi):
    """``round(v)`` (half to even, as Python's) saturated to [lo, hi]; NaN gives 0 (Python could not pack it)."""
    r = np.rint(v)
    if r >= hi:
        return hi
    if r <= lo:
        return lo
    if r == r:
        return int(r)
    return 0


@jit
def _dl_mul(x, y):
    """(hi, lo) with hi + lo = x·y exactly (Veltkamp-Dekker; what CPython's dl_mul computes)."""
    c = 134217729.0 * x  # 2**27 + 1
    xh = c - (c - x)
    xl = x - xh
    c = 134217729.0 * y
    yh = c - (c - y)
    yl = y - yh
    hi = x * y
    return hi, ((xh * yh - hi) + xh * yl + xl * yh) + xl * yl


@jit
def hypot(a, b):
    """``math.hypot(a, b)`` bit for bit: CPython's vector_norm (scaled, compensated sum of exact squares, one
    differential correction of the root), not libm's ``hypot``, which differs in the last bit for ~0.5 % of
    inputs. Infinite, NaN, zero and tiny (< 1e-300, where CPython rescales) inputs go to ``math.hypot``."""
    a = abs(a)
    b = abs(b)
    mx = a if a > b else b
    if not (mx < math.inf) or mx < 1e-300:  # inf, NaN, zero, subnormal
        return math.hypot(a, b)
    scale = math.ldexp(1.0, -math.frexp(mx)[1])
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for v in (a, b):
        v *= scale
        hi, lo = _dl_mul(v, v)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _dl_mul(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@jit
def ned_to_geodetic(lat0_deg, lon0_deg, alt0_m, north_m, east_m, down_m):
    """(lat_deg, lon_deg, alt_amsl_m) of a local NED point around the origin (lat0_deg, lon0_deg, alt0_m):
    :func:`quadsil_common.geo.ned_to_geodetic`, same operations, same order."""
    lat0 = lat0_deg * _RAD_PER_DEG
    lon0 = lon0_deg * _RAD_PER_DEG
    x = north_m / EARTH_RADIUS_M
    y = east_m / EARTH_RADIUS_M
    c = hypot(x, y)
    if c < 1e-15:
        return lat0_deg, lon0_deg, alt0_m - down_m
    sin_c = math.sin(c)
    cos_c = math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return lat * _DEG_PER_RAD, lon * _DEG_PER_RAD, alt0_m - down_m


@jit
def degrees(rad):
    """``math.degrees`` (CPython multiplies by 180/π)."""
    return rad * _DEG_PER_RAD
