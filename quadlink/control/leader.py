"""The leader's outer loop: position law -> thrust vector -> limits -> inverter.

Produces the attitude and thrust setpoint the inner loop (``attitude``) tracks. Positions
and velocities are world ENU [m, m/s]; the thrust vector v and thrust u are in N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import kernel
from quadlink.control.timestep import Clock

from .inverter import Bound, invert, limit_thrust_vector
from .pd import pd_step
from .rise import RiseGains, rise_step

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Limits:
    """What the vehicle may be asked for: tilt from vertical [rad] (pi/2: any tilt, never
    thrust pointing down) and total thrust [N]."""

    tilt_max: float
    thrust_min: float
    thrust_max: float


@kernel
def leader_rise_outer(
    integral: Array,
    e2_0: Array,
    residual: Array,
    e1: Array,
    e1_dot: Array,
    yaw_d: Array,
    dt: float,
    lam: Array,
    sigma: Array,
    ks: Array,
    beta: Array,
    tilt_max: float,
    u_min: Bound,
    u_max: Bound,
) -> tuple[Array, Array, Array, Array]:
    """RISE position law (Eq. 26) then the limited inverter (Eq. 11).

    e1 = xi_d - xi, e1_dot its derivative, (n, 3). Updates integral and residual in place.
    Returns (eta_d (n, 3), u (n,), v before limits (n, 3), limit flags (n,)).
    """
    v = rise_step(integral, e2_0, e1, e1_dot, dt, lam, sigma, ks, beta, residual)
    v_lim, flags = limit_thrust_vector(v, tilt_max, u_min, u_max)
    residual[:, :] = v - v_lim
    eta_d, u = invert(v_lim, yaw_d)
    return eta_d, u, v, flags


@kernel
def leader_pd_outer(
    e1: Array,
    e1_dot: Array,
    yaw_d: Array,
    weight_n: Array,
    kp: Array,
    kd: Array,
    tilt_max: float,
    u_min: Bound,
    u_max: Bound,
) -> tuple[Array, Array, Array, Array]:
    """The Section 5 baseline: v = Kp e + Kd de/dt + m g e3 (weight_n (n,) is m g [N])."""
    v = pd_step(e1, e1_dot, kp, kd)
    v[:, 2] += weight_n
    v_lim, flags = limit_thrust_vector(v, tilt_max, u_min, u_max)
    eta_d, u = invert(v_lim, yaw_d)
    return eta_d, u, v, flags


class LeaderRise:
    """Stateful leader outer loop for ``n`` leaders, clocked by the caller's timestamps."""

    def __init__(self, gains: RiseGains, limits: Limits, n: int = 1) -> None:
        self.gains = gains
        self.limits = limits
        self.n = n
        self.integral = np.zeros((n, 3))
        self.e2_0 = np.zeros((n, 3))
        self.residual = np.zeros((n, 3))
        self.clock = Clock("leader RISE")

    def reset(self) -> None:
        self.integral[:] = 0.0
        self.residual[:] = 0.0
        self.clock.reset()

    def update(self, t: float, e1: Array, e1_dot: Array, yaw_d: Array) -> tuple[Array, Array, Array, Array]:
        """See ``leader_rise_outer``; the first call after reset() fixes e2(0)."""
        e1 = np.ascontiguousarray(e1, dtype=np.float64).reshape(self.n, 3)
        e1_dot = np.ascontiguousarray(e1_dot, dtype=np.float64).reshape(self.n, 3)
        dt = self.clock.step(t)
        if dt is None:
            self.e2_0[:] = e1_dot + self.gains.lam * e1
            dt = 0.0
        g, lim = self.gains, self.limits
        return leader_rise_outer(
            self.integral,
            self.e2_0,
            self.residual,
            e1,
            e1_dot,
            np.ascontiguousarray(yaw_d, dtype=np.float64).reshape(self.n),
            dt,
            g.lam,
            g.sigma,
            g.ks,
            g.beta,
            lim.tilt_max,
            lim.thrust_min,
            lim.thrust_max,
        )
