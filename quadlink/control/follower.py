"""A follower's outer loop: ISMC (or PD) acceleration -> thrust vector -> limits -> inverter.

The ISMC law commands an acceleration [m/s^2, world ENU]. A quadrotor turns it into a thrust
vector through its hover-thrust calibration (the thrust that holds it up, in N), which is
how real vehicles are flown (DESIGN.md s6): no mass model enters the law itself.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import Elem, inline_kernel, kernel
from quadlink.control.timestep import Clock

from .constants import GRAVITY
from .inverter import Bound, Vec3, invert, limit_thrust_vector
from .ismc import IsmcGains, ismc_step
from .leader import Limits

Array = NDArray[np.float64]


@inline_kernel
def formation_error_row(
    pos_leader: Vec3,
    vel_leader: Vec3,
    yaw_leader: float,
    yaw_rate_leader: float,
    offset: Vec3,
    offset_rate: Vec3,
    pos: Vec3,
    vel: Vec3,
) -> tuple[Vec3, Vec3]:
    """``formation_error`` of one follower: (e, de/dt)."""
    c = np.cos(yaw_leader)
    s = np.sin(yaw_leader)
    d0 = c * offset[0] - s * offset[1]
    d1 = s * offset[0] + c * offset[1]
    d0_dot = c * offset_rate[0] - s * offset_rate[1] - yaw_rate_leader * d1
    d1_dot = s * offset_rate[0] + c * offset_rate[1] + yaw_rate_leader * d0
    e = (pos_leader[0] + d0 - pos[0], pos_leader[1] + d1 - pos[1], pos_leader[2] + offset[2] - pos[2])
    e_dot = (
        vel_leader[0] + d0_dot - vel[0],
        vel_leader[1] + d1_dot - vel[1],
        vel_leader[2] + offset_rate[2] - vel[2],
    )
    return e, e_dot


@kernel
def formation_error(
    pos_leader: Array,
    vel_leader: Array,
    yaw_leader: Array,
    yaw_rate_leader: Array,
    offset: Array,
    offset_rate: Array,
    pos: Array,
    vel: Array,
) -> tuple[Array, Array]:
    """e = P_L + R_z(psi_L) d - P_F and its derivative (Eq. 53-55), (n, 3) each.

    offset d and its rate are in the leader's heading frame (x forward, y left, z up).
    """
    n = pos.shape[0]
    e = np.empty((n, 3))
    e_dot = np.empty((n, 3))
    for i in range(n):
        ei, ei_dot = formation_error_row(
            _row(pos_leader, i),
            _row(vel_leader, i),
            yaw_leader[i],
            yaw_rate_leader[i],
            _row(offset, i),
            _row(offset_rate, i),
            _row(pos, i),
            _row(vel, i),
        )
        for j in range(3):
            e[i, j] = ei[j]
            e_dot[i, j] = ei_dot[j]
    return e, e_dot


@inline_kernel
def _row(a: Array, i: int) -> Vec3:
    return a[i, 0], a[i, 1], a[i, 2]


@inline_kernel
def thrust_vector_row(accel: Vec3, hover_thrust_n: float) -> Vec3:
    """``accel_to_thrust_vector`` of one vehicle."""
    scale = hover_thrust_n / GRAVITY
    return (accel[0] + 0.0) * scale, (accel[1] + 0.0) * scale, (accel[2] + 0.0 + GRAVITY) * scale


@kernel
def accel_to_thrust_vector(accel: Array, hover_thrust_n: Array) -> Array:
    """Thrust vector [N] (n, 3) that gives world acceleration accel (n, 3) to a vehicle whose
    hover thrust is hover_thrust_n (n,)."""
    n = accel.shape[0]
    v = np.empty((n, 3))
    for i in range(n):
        v[i, 0], v[i, 1], v[i, 2] = thrust_vector_row(_row(accel, i), hover_thrust_n[i])
    return v


@inline_kernel
def accel_cut(v: Elem, v_limited: Elem, hover_thrust_n: Elem) -> Elem:
    """What the limits cut off a thrust vector's component, in the acceleration units of the
    ISMC's anti-windup (through the hover calibration, as the vector was made)."""
    return (v - v_limited) * GRAVITY / hover_thrust_n


@kernel
def follower_ismc_outer(
    p_hat: Array,
    residual: Array,
    e: Array,
    e_dot: Array,
    yaw_d: Array,
    hover_thrust_n: Array,
    dt: float | Array,  # [s]: one for every row, (n, 1) one each, or (n, 3) / (3,) per axis
    mu: Array,
    k: Array,
    c: Array,
    eps: Array,
    tilt_max: float,
    u_min: Bound,
    u_max: Bound,
) -> tuple[Array, Array, Array, Array, Array]:
    """ISMC (Eq. 60) for quadrotor followers, then the limited inverter.

    Returns (eta_d (n, 3), u (n,), accel (n, 3), v before limits (n, 3), flags (n,)).
    residual is kept in acceleration units, so the hold test matches the ISMC update.
    """
    a = ismc_step(p_hat, e, e_dot, dt, mu, k, c, eps, residual)
    v = accel_to_thrust_vector(a, hover_thrust_n)
    v_lim, flags = limit_thrust_vector(v, tilt_max, u_min, u_max)
    for j in range(3):
        residual[:, j] = accel_cut(v[:, j], v_lim[:, j], hover_thrust_n)
    eta_d, u = invert(v_lim, yaw_d)
    return eta_d, u, a, v, flags


class FollowerIsmc:
    """Stateful outer loop for ``n`` quadrotor followers: ISMC -> thrust vector -> limits ->
    inverter, clocked by the caller's timestamps (the flight loop's per-tick API)."""

    def __init__(self, gains: IsmcGains, limits: Limits, hover_thrust_n: Array, n: int = 1) -> None:
        self.gains = gains
        self.limits = limits
        self.n = n
        self.hover_thrust_n = np.ascontiguousarray(hover_thrust_n, dtype=np.float64).reshape(n)
        self.p_hat = np.zeros((n, 3))
        self.residual = np.zeros((n, 3))
        self.clock = Clock("ISMC")

    def reset(self) -> None:
        self.p_hat[:] = 0.0
        self.residual[:] = 0.0
        self.clock.reset()

    def update(
        self, t: float, e: Array, e_dot: Array, yaw_d: Array
    ) -> tuple[Array, Array, Array, Array, Array]:
        """See ``follower_ismc_outer``: (eta_d, u [N], accel, v before limits, flags)."""
        dt = self.clock.step(t) or 0.0
        g, lim = self.gains, self.limits
        return follower_ismc_outer(
            self.p_hat,
            self.residual,
            np.ascontiguousarray(e, dtype=np.float64).reshape(self.n, 3),
            np.ascontiguousarray(e_dot, dtype=np.float64).reshape(self.n, 3),
            np.ascontiguousarray(yaw_d, dtype=np.float64).reshape(self.n),
            self.hover_thrust_n,
            g.adapt_dt(dt),
            g.mu,
            g.k,
            g.c,
            g.eps,
            lim.tilt_max,
            lim.thrust_min,
            lim.thrust_max,
        )
