"""Tracking differentiator, paper Eq. (12)-(14).

x1 tracks the input signal, x2 its derivative and dx2/dt its second derivative; r [rad/s^2]
bounds how fast x2 may change. Stepped by forward Euler at the caller's rate: run it at the
attitude loop's rate on the held setpoint (DESIGN.md s6: at 50 Hz it chatters).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import Elem, inline_kernel, kernel
from quadlink.control.timestep import Clock

Array = NDArray[np.float64]

TWO_PI = 2.0 * np.pi


@kernel
def wrap_pi(a: Array) -> Array:
    """Wrap angles to [-pi, pi)."""
    return (a + np.pi) % TWO_PI - np.pi


@inline_kernel
def wrap_angle(a: float) -> float:
    """``wrap_pi`` of one angle, bit for bit: the modulo (the costly part) is skipped where it
    would return its operand unchanged, which is nearly always."""
    b = a + np.pi
    if not 0.0 <= b < TWO_PI:
        b = b % TWO_PI
    return b - np.pi


@inline_kernel
def td_law(x1: Elem, x2: Elem, err: Elem, r: float, dt: float) -> tuple[Elem, Elem, Elem]:
    """One Euler step of Eq. (12) on values or arrays: (x1, x2, dx2/dt) after it. err is the
    tracking error x1 - target, already wrapped to [-pi, pi) so that a yaw setpoint crossing
    +-pi is tracked the short way round (roll and pitch never reach the wrap)."""
    accel = -r * np.sign(err + x2 * np.abs(x2) / (2.0 * r))
    return x1 + dt * x2, x2 + dt * accel, accel


@kernel
def td_step(x1: Array, x2: Array, target: Array, r: float, dt: float) -> Array:
    """One Euler step of Eq. (12) on (n, 3) states, in place; returns dx2/dt."""
    x1_next, x2_next, accel = td_law(x1, x2, wrap_pi(x1 - target), r, dt)
    x1[:] = x1_next
    x2[:] = x2_next
    return accel


class TrackingDifferentiator:
    """Eq. (12) for ``n`` vehicles x 3 angles. The first update starts at the input, at rest."""

    def __init__(self, r: float, n: int = 1) -> None:
        if not r > 0.0:
            raise ValueError(f"tracking differentiator r must be > 0, got {r}")
        self.r = float(r)
        self.n = n
        self.x1 = np.zeros((n, 3))
        self.x2 = np.zeros((n, 3))
        self.clock = Clock("tracking differentiator")

    def reset(self) -> None:
        self.clock.reset()
        self.x1[:] = 0.0
        self.x2[:] = 0.0

    def update(self, t: float, target: Array) -> tuple[Array, Array]:
        """Returns (x1, x2): the tracked signal and its derivative estimate, (n, 3) each."""
        target = np.ascontiguousarray(target, dtype=np.float64).reshape(self.n, 3)
        dt = self.clock.step(t)
        if dt is None:
            self.x1[:] = target
            self.x2[:] = 0.0
        else:
            td_step(self.x1, self.x2, target, self.r, dt)
        return self.x1, self.x2
