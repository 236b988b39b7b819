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

from quadlink.control.jit import kernel

Array = NDArray[np.float64]
Bound = float | Array  # a thrust bound [N]: one for all vehicles, or one each (n,)

TILT_LIMITED = 1
THRUST_LIMITED = 2


@kernel
def limit_thrust_vector(v: Array, tilt_max: float, u_min: Bound, u_max: Bound) -> tuple[Array, Array]:
    """Project v (n, 3) into the flyable set; returns (v_limited (n, 3), flags (n,)).

    tilt_max = pi/2 is the half-space v_z >= 0: any tilt, but never thrust pointing down (the
    paper's scenario); tilt_max >= pi disables the cone altogether. flags is a bit set of
    TILT_LIMITED and THRUST_LIMITED, as float for array arithmetic.
    """
    n = v.shape[0]
    out = v.copy()
    flags = np.zeros(n)
    if tilt_max < np.pi:
        sa = np.sin(tilt_max)
        ca = np.cos(tilt_max)
        h = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
        over = np.arctan2(h, v[:, 2]) > tilt_max
        # Nearest point on the cone's surface; the apex when v points into the polar cone.
        p = np.maximum(h * sa + v[:, 2] * ca, 0.0)
        h_new = np.where(over, p * sa, h)
        scale_h = np.where(h > 0.0, h_new / np.maximum(h, 1e-300), 0.0)
        # np.where, not a multiply by h/h: an untouched v must come out bit for bit, or the
        # anti-windup would read rounding noise as a limit.
        out[:, 0] = np.where(over, v[:, 0] * scale_h, v[:, 0])
        out[:, 1] = np.where(over, v[:, 1] * scale_h, v[:, 1])
        out[:, 2] = np.where(over, p * ca, v[:, 2])
        flags += np.where(over, float(TILT_LIMITED), 0.0)
    u = np.sqrt(out[:, 0] ** 2 + out[:, 1] ** 2 + out[:, 2] ** 2)
    low = u < u_min
    high = u > u_max
    # Below the floor, keep the horizontal demand and make up the rest vertically: the
    # direction of a nearly zero v is noise, and scaling it up would command a wild tilt.
    h2 = out[:, 0] ** 2 + out[:, 1] ** 2
    z_floor = np.sqrt(np.maximum(u_min * u_min - h2, 0.0))
    scale = np.where(high, u_max / np.maximum(u, 1e-300), 1.0)
    out[:, 0] = out[:, 0] * scale
    out[:, 1] = out[:, 1] * scale
    out[:, 2] = np.where(low, z_floor, out[:, 2] * scale)
    flags += np.where(low | high, float(THRUST_LIMITED), 0.0)
    return out, flags


@kernel
def invert(v: Array, yaw_d: Array) -> tuple[Array, Array]:
    """Eq. (11) on an already limited v (n, 3) and desired yaw (n,).

    Returns eta_d (n, 3) = [phi_d, theta_d, psi_d] and u (n,) = |v|. Pitch uses atan2, which
    equals Eq. (11)'s atan for v_z > 0 and stays consistent with Eq. (10) at v_z = 0.
    """
    n = v.shape[0]
    u = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2 + v[:, 2] ** 2)
    s = np.sin(yaw_d)
    c = np.cos(yaw_d)
    ratio = (v[:, 0] * s - v[:, 1] * c) / np.maximum(u, 1e-12)
    eta = np.empty((n, 3))
    eta[:, 0] = np.arcsin(np.minimum(np.maximum(ratio, -1.0), 1.0))
    eta[:, 1] = np.arctan2(v[:, 0] * c + v[:, 1] * s, v[:, 2])
    eta[:, 2] = yaw_d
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
