"""The simulator's own geodesy: world ENU (the tangent plane at the fleet's home) -> WGS-84
latitude, longitude and height, for GLOBAL_POSITION_INT and HOME_POSITION.

Written apart from ``quadlink.model.frames`` on purpose, and by another method (DESIGN.md s2): quadlink
goes geodetic -> ECEF -> ENU; this goes ENU -> ECEF and then back to geodetic by Vermeille's
closed form (H. Vermeille, "Direct transformation from geocentric coordinates to geodetic
coordinates", Journal of Geodesy 76, 2002, 451-454), so that a mistake on one side shows up as
a misplaced vehicle instead of cancelling out. Both are tested against GeographicLib.
"""

from __future__ import annotations

import math

import numpy as np

A = 6378137.0  # WGS-84 semi-major axis [m]
F = 1.0 / 298.257223563  # WGS-84 flattening
B = A * (1.0 - F)  # semi-minor axis [m]
E2 = 1.0 - (B / A) ** 2  # first eccentricity squared


def _home_ecef(lat: float, lon: float, h: float) -> tuple[float, float, float]:
    """ECEF [m] of a point given in radians, by the normal's foot on the ellipsoid."""
    cl, sl = math.cos(lat), math.sin(lat)
    # a^2 / sqrt(a^2 cos^2 + b^2 sin^2) is the prime-vertical radius, written without e^2
    n = A * A / math.hypot(A * cl, B * sl)
    return (n + h) * cl * math.cos(lon), (n + h) * cl * math.sin(lon), (n * (B / A) ** 2 + h) * sl


def _enu_to_ecef(pos_enu: np.ndarray, lat: float, lon: float) -> tuple[float, float, float]:
    """An ENU vector at (lat, lon) in ECEF axes: the columns of the local axes."""
    e, n, u = (float(c) for c in pos_enu)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    east, north, up = (-so, co, 0.0), (-sl * co, -sl * so, cl), (cl * co, cl * so, sl)
    return tuple(e * east[k] + n * north[k] + u * up[k] for k in range(3))  # type: ignore[return-value]


def _ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """(lat rad, lon rad, height m) of an ECEF point by Vermeille's closed form; exact for any
    point outside the ellipsoid's evolute (farther than about 43 km from the earth's centre)."""
    e4 = E2 * E2
    rho = math.hypot(x, y)
    p = rho * rho / (A * A)
    q = (1.0 - E2) / (A * A) * z * z
    r = (p + q - e4) / 6.0
    s = e4 * p * q / (4.0 * r**3)
    t = (1.0 + s + math.sqrt(s * (2.0 + s))) ** (1.0 / 3.0)
    u = r * (1.0 + t + 1.0 / t)
    v = math.sqrt(u * u + e4 * q)
    w = E2 * (u + v - q) / (2.0 * v)
    k = math.sqrt(u + v + w * w) - w
    d = k * rho / (k + E2)
    lat = 2.0 * math.atan2(z, d + math.hypot(d, z))
    height = (k + E2 - 1.0) / k * math.hypot(d, z)
    return lat, math.atan2(y, x), height


def enu_to_geodetic(pos_enu: np.ndarray, home: tuple[float, float, float]) -> tuple[float, float, float]:
    """(lat deg, lon deg, height m) of a world-ENU point [m] relative to home (lat deg, lon deg,
    height m): the point on the WGS-84 ellipsoid, not on a flat earth."""
    lat0, lon0 = math.radians(home[0]), math.radians(home[1])
    x0, y0, z0 = _home_ecef(lat0, lon0, home[2])
    dx, dy, dz = _enu_to_ecef(pos_enu, lat0, lon0)
    lat, lon, h = _ecef_to_geodetic(x0 + dx, y0 + dy, z0 + dz)
    return math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0, h


def wire_position(pos_enu: np.ndarray, home: tuple[float, float, float]) -> tuple[int, int, float]:
    """(lat 1e-7 deg, lon 1e-7 deg, altitude m) as GLOBAL_POSITION_INT and HOME_POSITION carry
    them (the integers are the message's; the altitude is left to the caller's units)."""
    lat, lon, h = enu_to_geodetic(pos_enu, home)
    return round(lat * 1e7), round(lon * 1e7), h
