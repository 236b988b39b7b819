"""Frame conversions: the only place in quadlink where a frame changes (DESIGN.md s4).

Inside quadlink: world ENU (x east, y north, z up), body FLU, Euler ZYX angles as the paper
writes them (yaw 0 faces east, counter-clockwise positive). MAVLink: world NED, body FRD,
yaw 0 faces north, clockwise positive. Quaternions are (w, x, y, z) arrays, Hamilton
convention, rotating the first frame of their name into the second (``q_ned_frd``: LOCAL_NED
-> BODY_FRD, as ``SET_ATTITUDE_TARGET.q`` is defined).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# The WGS-84 ellipsoid (NIMA TR8350.2): what GPS positions, HOME_POSITION and
# GLOBAL_POSITION_INT are given on.
WGS84_A_M = 6378137.0  # equatorial radius
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


def wrap_pi(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ned_to_enu(v_ned: Array) -> Array:
    """A world vector (..., 3) from NED to ENU: swap x and y, flip z."""
    v = np.asarray(v_ned, dtype=np.float64)
    return v[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


def ned_xyz_to_enu(x: float, y: float, z: float) -> Array:
    """NED components -> an ENU vector (3,): the fast form of ``ned_to_enu`` for the three
    fields of a MAVLink message (the array form costs more than the rest of a tick)."""
    return np.array([y, x, -z], dtype=np.float64)


def enu_to_ned(v_enu: Array) -> Array:
    """A world vector (..., 3) from ENU to NED (the swap is its own inverse)."""
    return ned_to_enu(v_enu)


def frd_to_flu(v_frd: Array) -> Array:
    """A body vector (..., 3) from FRD to FLU: flip y and z (its own inverse)."""
    v = np.asarray(v_frd, dtype=np.float64)
    return v * np.array([1.0, -1.0, -1.0])


flu_to_frd = frd_to_flu


def euler_ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """ZYX angles of one attitude, NED/FRD -> ENU/FLU: (roll, -pitch, pi/2 - yaw).

    R_enu_flu = T R_ned_frd B with T (NED->ENU) and B (FLU->FRD) both reflections-by-swap;
    conjugating by them negates the pitch and yaw rotations and turns yaw by a quarter.
    ``tests/test_frames.py`` checks this against the rotation matrices.
    """
    return roll, -pitch, wrap_pi(math.pi / 2.0 - yaw)


def euler_enu_flu_to_ned_frd(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, wrap_pi(math.pi / 2.0 - yaw)  # the map is its own inverse


def quat_of_euler(roll: float, pitch: float, yaw: float) -> Array:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), with w >= 0."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    q = np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    return q if q[0] >= 0.0 else -q


def euler_of_quat(q: Array | Sequence[float]) -> tuple[float, float, float]:
    """ZYX (roll, pitch, yaw) of a quaternion (w, x, y, z); normalizes it first."""
    w, x, y, z = (float(c) for c in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rot_of_euler(roll: float, pitch: float, yaw: float) -> Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll): body -> world (paper Eq. 4)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )


def q_ned_frd_of_euler_enu_flu(roll: float, pitch: float, yaw: float) -> Array:
    """The SET_ATTITUDE_TARGET quaternion (LOCAL_NED -> BODY_FRD) of an ENU/FLU attitude."""
    return quat_of_euler(*euler_enu_flu_to_ned_frd(roll, pitch, yaw))


def euler_enu_flu_of_q_ned_frd(q_ned_frd: Array) -> tuple[float, float, float]:
    """ENU/FLU ZYX angles of an ATTITUDE_QUATERNION / SET_ATTITUDE_TARGET quaternion."""
    return euler_ned_frd_to_enu_flu(*euler_of_quat(q_ned_frd))


def body_rates_frd_to_euler_rates_enu_flu(
    roll: float, pitch: float, rates_frd: Array | Sequence[float]
) -> Array:
    """Euler-angle rates (d roll, d pitch, d yaw) [rad/s] in ENU/FLU angles, from FRD body
    rates and the ENU/FLU roll and pitch: eta_dot = W(eta)^-1 omega_flu."""
    p, q, r = float(rates_frd[0]), -float(rates_frd[1]), -float(rates_frd[2])  # FRD -> FLU
    cr, sr = math.cos(roll), math.sin(roll)
    cp = math.cos(pitch)
    tp = math.tan(pitch)
    if abs(cp) < 1e-6:
        cp = math.copysign(1e-6, cp)
    return np.array([p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp])


def wind_enu_from_bearing(speed_m_s: float, from_deg: float) -> tuple[float, float, float]:
    """A wind as meteorology gives it (the compass bearing it blows FROM, degrees clockwise
    from north) as the air's velocity in world ENU [m/s]: from the north (0) it blows towards
    -y, from the west (270) towards +x."""
    b = math.radians(from_deg)
    return (-speed_m_s * math.sin(b) + 0.0, -speed_m_s * math.cos(b) + 0.0, 0.0)  # + 0.0: no -0.0


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> Array:
    """Earth-centred, earth-fixed position [m] of a WGS-84 point (height above the ellipsoid)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)  # prime-vertical radius
    return np.array(
        [
            (n + alt_m) * cos_lat * math.cos(lon),
            (n + alt_m) * cos_lat * math.sin(lon),
            (n * (1.0 - WGS84_E2) + alt_m) * sin_lat,
        ]
    )


def ecef_to_enu(d_ecef: Array, lat0_deg: float, lon0_deg: float) -> Array:
    """An ECEF vector (3,) [m] in the local east-north-up axes at (lat0, lon0)."""
    lat, lon = math.radians(lat0_deg), math.radians(lon0_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    dx, dy, dz = (float(c) for c in d_ecef)
    return np.array(
        [
            -so * dx + co * dy,
            -sl * co * dx - sl * so * dy + cl * dz,
            cl * co * dx + cl * so * dy + sl * dz,
        ]
    )


def geodetic_to_enu(
    lat_deg: float, lon_deg: float, alt_m: float, origin: tuple[float, float, float]
) -> Array:
    """ENU position [m] of a WGS-84 point relative to origin (lat_deg, lon_deg, alt_m): exact
    (through ECEF, the tangent plane at the origin), not a flat-earth approximation, which a
    sphere makes 2 cm wrong over 12 m and 1.2 m over 1 km. Heights are taken as the
    ellipsoid's: MAVLink's AMSL altitudes differ from them by the geoid height, which moves
    all of a formation alike (its slope, at most a few centimetres per kilometre, is the
    error left)."""
    lat0, lon0, alt0 = origin
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - geodetic_to_ecef(lat0, lon0, alt0)
    return ecef_to_enu(d, lat0, lon0)


def euler_of_quats(q: Array) -> Array:
    """ZYX (roll, pitch, yaw) (m, 3) of quaternions (m, 4) (w, x, y, z): ``euler_of_quat``
    for a whole log at once. Rows that are not quaternions (zero, NaN) give NaN."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.sqrt(np.sum(q * q, axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = (q / np.where(norm > 0.5, norm, np.nan)[:, None]).T
        roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def eulers_ned_frd_to_enu_flu(euler_ned_frd: Array) -> Array:
    """``euler_ned_frd_to_enu_flu`` over rows (m, 3)."""
    e = np.asarray(euler_ned_frd, dtype=np.float64)
    yaw = (math.pi / 2.0 - e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    return np.stack([e[:, 0], -e[:, 1], yaw], axis=1)


def eulers_enu_flu_of_q_ned_frd(q_ned_frd: Array) -> Array:
    """ENU/FLU ZYX angles (m, 3) of ATTITUDE_QUATERNION / SET_ATTITUDE_TARGET quaternions (m, 4)."""
    return eulers_ned_frd_to_enu_flu(euler_of_quats(q_ned_frd))


def body_rates_frd_to_flu(rates_frd: Array) -> Array:
    """Body rates (..., 3) FRD -> FLU (a body vector like any other)."""
    return frd_to_flu(rates_frd)


__all__ = [
    "WGS84_A_M",
    "WGS84_E2",
    "WGS84_F",
    "body_rates_frd_to_euler_rates_enu_flu",
    "body_rates_frd_to_flu",
    "ecef_to_enu",
    "enu_to_ned",
    "euler_enu_flu_of_q_ned_frd",
    "euler_enu_flu_to_ned_frd",
    "euler_ned_frd_to_enu_flu",
    "euler_of_quat",
    "euler_of_quats",
    "eulers_enu_flu_of_q_ned_frd",
    "eulers_ned_frd_to_enu_flu",
    "flu_to_frd",
    "frd_to_flu",
    "geodetic_to_ecef",
    "geodetic_to_enu",
    "ned_to_enu",
    "ned_xyz_to_enu",
    "q_ned_frd_of_euler_enu_flu",
    "quat_of_euler",
    "rot_of_euler",
    "wrap_pi",
]
