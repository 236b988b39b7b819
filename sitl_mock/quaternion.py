"""Quaternion kernels for the autopilots' attitude controllers, in the plant's frames.

Quaternions are (w, x, y, z) tuples rotating body FLU into world ENU, built from the plant's
Euler ZYX angles; vectors are 3-tuples. Tuples, not arrays: inside the fleet's compiled loop
they cost no allocation. The autopilots write their laws in NED/FRD; every law used here (tilt
and heading split, rotation-vector errors) is the same in any right-handed pair of frames, so
nothing is converted. Kept apart from ``sitl_mock.frames`` (the wire) and from quadlink's frames
on purpose, as the rest of the simulator's rotation code is.
"""

from __future__ import annotations

import math

from quadlink.control import kernel

Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]


@kernel
def q_of_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """Rz(yaw) Ry(pitch) Rx(roll), the paper's Eq. (4)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@kernel
def q_mul(a: Quat, b: Quat) -> Quat:
    return (
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )


@kernel
def q_inv(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


@kernel
def q_normalized(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n <= 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@kernel
def q_canonical(q: Quat) -> Quat:
    """The same rotation with w >= 0 (the antipodal ambiguity resolved)."""
    if q[0] < 0.0:
        return (-q[0], -q[1], -q[2], -q[3])
    return q


@kernel
def q_rotate(q: Quat, v: Vec) -> Vec:
    """q v q^-1."""
    w, x, y, z = q
    # t = 2 (q_vec x v); v' = v + w t + q_vec x t
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


@kernel
def q_axis_z(q: Quat) -> Vec:
    """The body z axis in the world (the thrust direction), R e3."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


@kernel
def q_from_rotation_vector(v: Vec) -> Quat:
    angle = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if angle < 1e-12:
        return (1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2])
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), v[0] * s, v[1] * s, v[2] * s)


@kernel
def q_rotation_vector(q: Quat) -> Vec:
    """Axis times angle of q, the angle in [-pi, pi] (the shorter way round)."""
    w, x, y, z = q_canonical(q)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    angle = 2.0 * math.atan2(s, w)
    return (x / s * angle, y / s * angle, z / s * angle)


@kernel
def q_between(src: Vec, dst: Vec) -> Quat:
    """The shortest rotation taking the direction src to dst (PX4 matrix::Quaternion(src, dst))."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dot < 0.0:
        # opposite directions: half a turn about an axis perpendicular to src
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            e = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            e = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        return q_normalized(
            (
                0.0,
                src[1] * e[2] - src[2] * e[1],
                src[2] * e[0] - src[0] * e[2],
                src[0] * e[1] - src[1] * e[0],
            )
        )
    n2 = (src[0] ** 2 + src[1] ** 2 + src[2] ** 2) * (dst[0] ** 2 + dst[1] ** 2 + dst[2] ** 2)
    return q_normalized((dot + math.sqrt(n2), cx, cy, cz))


@kernel
def body_rates(roll: float, pitch: float, d_roll: float, d_pitch: float, d_yaw: float) -> Vec:
    """What a gyro reads (p, q, r, body FLU) from the plant's Euler-angle rates (Eq. 5 inverted)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (d_roll - sp * d_yaw, cr * d_pitch + sr * cp * d_yaw, -sr * d_pitch + cr * cp * d_yaw)


@kernel
def euler_of_body(roll: float, pitch: float, v: Vec) -> Vec:
    """A body-axis vector (rates, accelerations) on the Euler axes, Eq. (5)."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp = max(math.cos(pitch), 1e-3)
    tp = math.sin(pitch) / cp
    return (v[0] + sr * tp * v[1] + cr * tp * v[2], cr * v[1] - sr * v[2], (sr * v[1] + cr * v[2]) / cp)
