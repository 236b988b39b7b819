"""The simulator's own frame conversions, kept apart from ``quadlink.model.frames`` on purpose: a
frame bug on one side then shows up as a wrong flight instead of cancelling out.

Inside the plant: world ENU (x east, y north, z up), body FLU, Euler ZYX (roll, pitch, yaw)
as the paper writes them (yaw 0 faces east). On the wire (MAVLink): world NED, body FRD,
yaw 0 faces north and grows clockwise seen from above.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# ENU -> NED swaps x and y and flips z; FLU -> FRD flips y and z.
_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def vec_enu_to_ned(v: Array) -> Array:
    v = np.asarray(v, dtype=np.float64)
    return v[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


def vec_ned_to_enu(v: Array) -> Array:
    return vec_enu_to_ned(v)  # the swap is its own inverse


def rot_zyx(roll: float, pitch: float, yaw: float) -> Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll): body -> world, paper Eq. (4)."""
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


def euler_of(r: Array) -> tuple[float, float, float]:
    """Euler ZYX (roll, pitch, yaw) of a rotation matrix."""
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return roll, pitch, yaw


def wrap(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_wrap = wrap


def euler_enu_flu_to_ned_frd(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Same attitude, other frames. R_ned_frd = T R_enu_flu B with T = Rx(pi) Rz(-pi/2) and
    B = Rx(pi); conjugating by Rx(pi) flips the z and y rotations, so the angles map as
    (roll, -pitch, pi/2 - yaw). ``euler_via_matrices`` computes it the long way (tests)."""
    return roll, -pitch, _wrap(math.pi / 2 - yaw)


def euler_ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, _wrap(math.pi / 2 - yaw)  # the map is its own inverse


def euler_via_matrices(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return euler_of(_ENU_TO_NED @ rot_zyx(roll, pitch, yaw) @ _FLU_TO_FRD)


def quat_of_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll), w >= 0."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)


def quat_of(r: Array) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    t = float(r[0, 0] + r[1, 1] + r[2, 2])
    if t > 0.0:
        s = math.sqrt(t + 1.0) * 2.0
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2.0
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2.0
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2.0
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    w, x, y, z = (float(c) for c in q)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    return w, x, y, z


def rot_of_quat(q: tuple[float, float, float, float] | Array) -> Array:
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def body_rates_flu(roll: float, pitch: float, euler_rates: Array) -> Array:
    """Body rates (p, q, r) from Euler-angle rates: the inverse of paper Eq. (5)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    d_roll, d_pitch, d_yaw = (float(c) for c in euler_rates)
    return np.array([d_roll - sp * d_yaw, cr * d_pitch + sr * cp * d_yaw, -sr * d_pitch + cr * cp * d_yaw])


def euler_rates_of(roll: float, pitch: float, rates_flu: tuple[float, float, float]) -> Array:
    """Euler-angle rates from body rates: paper Eq. (5)."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    p, q, r = rates_flu
    return np.array([p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp])


def rates_flu_to_frd(rates: Array) -> Array:
    return np.array([rates[0], -rates[1], -rates[2]], dtype=np.float64)
