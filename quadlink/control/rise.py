"""RISE law in its integral form (paper Eq. 15-17 with the tanh form 26, and 42-44, 51).

Eq. (26) integrates (Ks + I) e3 with e3 = de2/dt + sigma e2. Integrating the de2/dt part in
closed form gives

    out(t) = (Ks + 1) (e2(t) - e2(0)) + integral_0^t [(Ks + 1) sigma e2 + beta tanh(e2)] dt

which needs no acceleration measurement. The law is model-free: no mass, inertia or gravity
appears. The same law serves the position loop (out = virtual input v [N], Eq. 26) and the
attitude loop (out = torque tau [N m], Eq. 51).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import Elem, inline_kernel, kernel
from quadlink.control.timestep import Clock

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RiseGains:
    """Diagonal gains, each shape (3,).

    lam: lambda (position) or gamma (attitude), 1/s, each > 1/2.
    sigma: sigma (position) or delta (attitude), 1/s, each > 1/2.
    ks: Ks, the feedback gain (dimension of out per unit of e2).
    beta: the robust (tanh) gain, same unit as out per second.
    """

    lam: Array
    sigma: Array
    ks: Array
    beta: Array

    def __post_init__(self) -> None:
        for name in ("lam", "sigma", "ks", "beta"):
            value = np.asarray(getattr(self, name), dtype=np.float64).reshape(3)
            object.__setattr__(self, name, value)


@inline_kernel
def rise_law(
    integral: Elem,
    e2_0: Elem,
    e1: Elem,
    e1_dot: Elem,
    dt: float,
    lam: Elem,
    sigma: Elem,
    ks: Elem,
    beta: Elem,
    residual: Elem,
) -> tuple[Elem, Elem]:
    """One sampled RISE update on values or arrays: (integral after the step, the output).

    The integral takes a right-endpoint step of length dt [s]. e2_0 is e2 at the law's
    start. residual is what a downstream limiter cut off the previous output (zero when
    nothing was limited): an axis whose integrand would push further into that limit is held
    (conditional-integration anti-windup). Every integrand term has the sign of e2, so the
    test is e2 * residual > 0.
    """
    e2 = e1_dot + lam * e1
    k1 = ks + 1.0
    rate = k1 * sigma * e2 + beta * np.tanh(e2)
    free = e2 * residual <= 0.0
    integral = integral + dt * rate * free
    return integral, k1 * (e2 - e2_0) + integral


@kernel
def rise_step(
    integral: Array,
    e2_0: Array,
    e1: Array,
    e1_dot: Array,
    dt: float,
    lam: Array,
    sigma: Array,
    ks: Array,
    beta: Array,
    residual: Array,
) -> Array:
    """``rise_law`` on (n, 3) arrays (gains (3,)), the integral updated in place; returns the
    law's output, shape (n, 3)."""
    integral_next, out = rise_law(integral, e2_0, e1, e1_dot, dt, lam, sigma, ks, beta, residual)
    integral[:] = integral_next
    return out


class Rise:
    """Stateful RISE law for ``n`` vehicles at once.

    ``update(t, e1, e1_dot)`` takes the caller's timestamp t [s]; the first call after
    construction or ``reset()`` fixes e2(0) and returns zero, as Eq. (26) does at t = 0.
    """

    def __init__(self, gains: RiseGains, n: int = 1) -> None:
        self.gains = gains
        self.n = n
        self.integral = np.zeros((n, 3))
        self.e2_0 = np.zeros((n, 3))
        self.clock = Clock("RISE")

    def reset(self) -> None:
        self.integral[:] = 0.0
        self.e2_0[:] = 0.0
        self.clock.reset()

    def update(self, t: float, e1: Array, e1_dot: Array, residual: Array | None = None) -> Array:
        e1 = np.ascontiguousarray(e1, dtype=np.float64).reshape(self.n, 3)
        e1_dot = np.ascontiguousarray(e1_dot, dtype=np.float64).reshape(self.n, 3)
        dt = self.clock.step(t)
        if dt is None:
            self.e2_0[:] = e1_dot + self.gains.lam * e1
            dt = 0.0
        res = (
            np.zeros((self.n, 3))
            if residual is None
            else np.ascontiguousarray(residual, dtype=np.float64).reshape(self.n, 3)
        )
        g = self.gains
        return rise_step(self.integral, self.e2_0, e1, e1_dot, dt, g.lam, g.sigma, g.ks, g.beta, res)
