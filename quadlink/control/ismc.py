"""Improved sliding-mode formation law (ISMC), paper Eq. (56), (59), (60).

    s      = de/dt + mu e                         (56)
    dP/dt  = a s,  P(0) = 0                       (59, read as the adaptive update; a = 1 there)
    u_F    = mu de/dt + k s + (c + eps) tanh(s) + P  (60)

e = P_L + d_i(t) - P_F is the formation error in the world frame [m]; u_F is the follower's
commanded acceleration [m/s^2]. P estimates the leader's acceleration and the disturbance,
so the law needs no model. The adaptive rate a (``IsmcGains.adapt``) is 1 in the paper; it
is what lets the law be slowed down as a whole (``gain_rule``): a has dimension 1/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import Elem, inline_kernel, kernel
from quadlink.control.timestep import Clock

Array = NDArray[np.float64]


@dataclass(frozen=True)
class IsmcGains:
    """Diagonal gains, each shape (3,): mu [1/s], k [1/s], c and eps [m/s^2], and the adaptive
    rate adapt [1/s^2] (1 in the paper)."""

    mu: Array
    k: Array
    c: Array
    eps: Array
    adapt: Array = field(default_factory=lambda: np.ones(3))

    def __post_init__(self) -> None:
        for name in ("mu", "k", "c", "eps", "adapt"):
            value = np.array(getattr(self, name), dtype=np.float64).reshape(3)
            object.__setattr__(self, name, value)

    def adapt_dt(self, dt: float | Array) -> float | Array:
        """The adaptive update's step: dt as it is at the paper's rate (1), else dt * adapt.
        The kernels step P by dt * s; passing dt * a makes that dP/dt = a s exactly."""
        if np.all(self.adapt == 1.0):
            return dt
        return np.asarray(dt, dtype=np.float64) * self.adapt


@inline_kernel
def ismc_law(
    p_hat: Elem,
    e: Elem,
    e_dot: Elem,
    dt: float | Elem,
    mu: Elem,
    k: Elem,
    c: Elem,
    eps: Elem,
    residual: Elem,
) -> tuple[Elem, Elem]:
    """One sampled ISMC update on values or arrays: (P after the step, the command u_F).

    residual is what a downstream limiter cut off the previous command (zero if nothing):
    an axis whose update (of sign s) would push further into the limit is held.
    """
    s = e_dot + mu * e
    free = s * residual <= 0.0
    p_hat = p_hat + dt * s * free
    return p_hat, mu * e_dot + k * s + (c + eps) * np.tanh(s) + p_hat


@kernel
def ismc_step(
    p_hat: Array,
    e: Array,
    e_dot: Array,
    dt: float | Array,  # [s]: one for every row, (n, 1) one each, or (n, 3) / (3,) per axis
    mu: Array,
    k: Array,
    c: Array,
    eps: Array,
    residual: Array,
) -> Array:
    """``ismc_law`` on (n, 3) arrays (gains (3,)), p_hat updated in place; returns u_F."""
    p_next, out = ismc_law(p_hat, e, e_dot, dt, mu, k, c, eps, residual)
    p_hat[:] = p_next
    return out


class Ismc:
    """Stateful ISMC law for ``n`` followers; timestamps come from the caller."""

    def __init__(self, gains: IsmcGains, n: int = 1) -> None:
        self.gains = gains
        self.n = n
        self.p_hat = np.zeros((n, 3))
        self.clock = Clock("ISMC")

    def reset(self) -> None:
        self.p_hat[:] = 0.0
        self.clock.reset()

    def update(self, t: float, e: Array, e_dot: Array, residual: Array | None = None) -> Array:
        dt = self.clock.step(t) or 0.0
        e = np.ascontiguousarray(e, dtype=np.float64).reshape(self.n, 3)
        e_dot = np.ascontiguousarray(e_dot, dtype=np.float64).reshape(self.n, 3)
        res = (
            np.zeros((self.n, 3))
            if residual is None
            else np.ascontiguousarray(residual, dtype=np.float64).reshape(self.n, 3)
        )
        g = self.gains
        return ismc_step(self.p_hat, e, e_dot, g.adapt_dt(dt), g.mu, g.k, g.c, g.eps, res)
