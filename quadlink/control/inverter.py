"""Inverter, paper Eq. (10)-(11): thrust vector v -> roll, pitch and total thrust.

Eq. (11) is singular at u -> 0 and turns pitch over at v_z <= 0. Before inverting, v is
brought into the set the vehicle can fly: a cone of half-angle ``tilt_max`` about world up
(projected onto the cone, which keeps more of the demand than clamping the vertical part
first) and a thrust range [u_min, u_max]. The caller learns which limit was active and what
was cut off (``residual``), so the integrators feeding v can stop winding up.

Frames: v is in the world frame, z up (ENU), in newtons; angles are Euler ZYX, radians.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import inline_kernel, kernel

Array = NDArray[np.float64]
Bound = float | Array  # a thrust bound [N]: one for all vehicles, or one each (n,)
Vec3 = tuple[float, float, float]

TILT_LIMITED = 1
THRUST_LIMITED = 2


@inline_kernel
def limit_row(
    v: Vec3, tilt_max: float, sin_tilt: float, cos_tilt: float, u_min: float, u_max: float
) -> tuple[Vec3, float]:
    """``limit_thrust_vector`` of one vector: (v limited, flags). sin_tilt and cos_tilt are
    those of tilt_max, computed once by the caller for all its rows."""
    v0, v1, v2 = v
    flags = 0.0
    if tilt_max < np.pi:
        h = np.sqrt(v0**2 + v1**2)
        if np.arctan2(h, v2) > tilt_max:
            # Nearest point on the cone's surface; the apex when v points into the polar cone.
            p = np.maximum(h * sin_tilt + v2 * cos_tilt, 0.0)
            scale_h = p * sin_tilt / np.maximum(h, 1e-300) if h > 0.0 else 0.0
            v0, v1, v2 = v0 * scale_h, v1 * scale_h, p * cos_tilt
            flags += TILT_LIMITED
        # else v is passed on bit for bit: the anti-windup would read rounding noise as a limit
    u = np.sqrt(v0**2 + v1**2 + v2**2)
    low = u < u_min
    high = u > u_max
    scale = u_max / np.maximum(u, 1e-300) if high else 1.0
    # Below the floor, keep the horizontal demand and make up the rest vertically: the
    # direction of a nearly zero v is noise, and scaling it up would command a wild tilt.
    v2 = np.sqrt(np.maximum(u_min * u_min - (v0**2 + v1**2), 0.0)) if low else v2 * scale
    if low or high:
        flags += THRUST_LIMITED
    return (v0 * scale, v1 * scale, v2), flags


@kernel
def limit_thrust_vector(v: Array, tilt_max: float, u_min: Bound, u_max: Bound) -> tuple[Array, Array]:
    """Project v (n, 3) into the flyable set; returns (v_limited (n, 3), flags (n,)).

    tilt_max = pi/2 is the half-space v_z >= 0: any tilt, but never thrust pointing down (the
    paper's scenario); tilt_max >= pi disables the cone altogether. flags is a bit set of
    TILT_LIMITED and THRUST_LIMITED, as float for array arithmetic.
    """
    n = v.shape[0]
    out = np.empty((n, 3))
    flags = np.empty(n)
    lo = np.empty(n)
    hi = np.empty(n)
    lo[:] = u_min
    hi[:] = u_max
    sin_tilt, cos_tilt = np.sin(tilt_max), np.cos(tilt_max)
    for i in range(n):
        o, flags[i] = limit_row((v[i, 0], v[i, 1], v[i, 2]), tilt_max, sin_tilt, cos_tilt, lo[i], hi[i])
        out[i, 0], out[i, 1], out[i, 2] = o
    return out, flags


@inline_kernel
def invert_row(v: Vec3, yaw_d: float) -> tuple[float, float, float]:
    """``invert`` of one vector: (phi_d, theta_d, u)."""
    v0, v1, v2 = v
    u = np.sqrt(v0**2 + v1**2 + v2**2)
    s = np.sin(yaw_d)
    c = np.cos(yaw_d)
    ratio = (v0 * s - v1 * c) / np.maximum(u, 1e-12)
    phi = np.arcsin(np.minimum(np.maximum(ratio, -1.0), 1.0))
    return phi, np.arctan2(v0 * c + v1 * s, v2), u


@kernel
def invert(v: Array, yaw_d: Array) -> tuple[Array, Array]:
    """Eq. (11) on an already limited v (n, 3) and desired yaw (n,).

    Returns eta_d (n, 3) = [phi_d, theta_d, psi_d] and u (n,) = |v|. Pitch uses atan2, which
    equals Eq. (11)'s atan for v_z > 0 and stays consistent with Eq. (10) at v_z = 0.
    """
    n = v.shape[0]
    u = np.empty(n)
    eta = np.empty((n, 3))
    for i in range(n):
        eta[i, 0], eta[i, 1], u[i] = invert_row((v[i, 0], v[i, 1], v[i, 2]), yaw_d[i])
        eta[i, 2] = yaw_d[i]
    return eta, u


@kernel
def thrust_vector(eta: Array, u: Array) -> Array:
    """Eq. (10): v (n, 3) from Euler angles (n, 3) and thrust u (n,); the inverse of invert."""
    phi = eta[:, 0]
    theta = eta[:, 1]
    psi = eta[:, 2]
    v = np.empty((eta.shape[0], 3))
    v[:, 0] = (np.cos(psi) * np.sin(theta) * np.cos(phi) + np.sin(phi) * np.sin(psi)) * u
    v[:, 1] = (np.sin(psi) * np.sin(theta) * np.cos(phi) - np.sin(phi) * np.cos(psi)) * u
    v[:, 2] = np.cos(theta) * np.cos(phi) * u
    return v
