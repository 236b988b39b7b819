"""The inner loop: tracking differentiator on the attitude setpoint, then the attitude RISE
(Eq. 12-14, 42-44, 51) -> body torque [N m].

eta = [roll, pitch, yaw] (Euler ZYX, rad) and its rate; e_eta1 = eta_d - eta uses the
inverter's output itself, and the differentiator supplies its derivative.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import kernel
from quadlink.control.timestep import Clock

from .differentiator import td_step, wrap_pi
from .pd import pd_step
from .rise import RiseGains, rise_step

Array = NDArray[np.float64]


@kernel
def attitude_errors(
    x1: Array, x2: Array, eta_d: Array, eta: Array, eta_dot: Array, r: float, dt: float
) -> tuple[Array, Array]:
    """Steps the differentiator (x1, x2 in place) on eta_d and returns (e1, e1_dot)."""
    td_step(x1, x2, eta_d, r, dt)
    return wrap_pi(eta_d - eta), x2 - eta_dot


@kernel
def attitude_rise(
    integral: Array,
    e2_0: Array,
    x1: Array,
    x2: Array,
    eta_d: Array,
    eta: Array,
    eta_dot: Array,
    dt: float,
    r: float,
    gamma: Array,
    delta: Array,
    ks: Array,
    beta: Array,
    residual: Array,
) -> Array:
    """Torque (n, 3) from the attitude RISE; integral, x1, x2 updated in place.

    residual (n, 3) is the torque the rotors could not produce last tick (commanded minus
    produced; zero when unsaturated): the integral stops winding up along it, as the outer
    loops' integrals do behind the inverter's limits.
    """
    e1, e1_dot = attitude_errors(x1, x2, eta_d, eta, eta_dot, r, dt)
    return rise_step(integral, e2_0, e1, e1_dot, dt, gamma, delta, ks, beta, residual)


@kernel
def attitude_pd(
    x1: Array,
    x2: Array,
    eta_d: Array,
    eta: Array,
    eta_dot: Array,
    dt: float,
    r: float,
    kp: Array,
    kd: Array,
) -> Array:
    """The Section 5 baseline torque Kp e + Kd de/dt, with the same differentiator."""
    e1, e1_dot = attitude_errors(x1, x2, eta_d, eta, eta_dot, r, dt)
    return pd_step(e1, e1_dot, kp, kd)


def sampled_gain_ratio(ks: Array, inertia: Array, rate_hz: float) -> Array:
    """(Ks + 1) dt / J per axis: the attitude RISE's rate feedback, sampled and held.

    Sampled at dt, the rate loop multiplies the rate error by 1 - (Ks + 1) dt / J each tick,
    so it is unstable once this ratio exceeds 2 (DESIGN.md s6: the paper's vehicle at 1 kHz
    is at 1.47; one 30 % lighter, at 2.1, diverges). This is a pre-flight check on the loop
    rate, not part of the law: the law itself never sees J.
    """
    return (np.asarray(ks) + 1.0) / (rate_hz * np.asarray(inertia))


class AttitudeRise:
    """Stateful inner loop for ``n`` vehicles (the companion loop's core)."""

    def __init__(self, gains: RiseGains, td_r: float, n: int = 1) -> None:
        self.gains = gains
        self.td_r = float(td_r)
        self.n = n
        self.integral = np.zeros((n, 3))
        self.e2_0 = np.zeros((n, 3))
        self.x1 = np.zeros((n, 3))
        self.x2 = np.zeros((n, 3))
        self.clock = Clock("attitude RISE")

    def reset(self) -> None:
        self.integral[:] = 0.0
        self.x2[:] = 0.0
        self.clock.reset()

    def update(
        self, t: float, eta_d: Array, eta: Array, eta_dot: Array, residual: Array | None = None
    ) -> Array:
        """Torque (n, 3) [N m]; residual: torque the actuators could not produce last time."""
        eta_d = np.ascontiguousarray(eta_d, dtype=np.float64).reshape(self.n, 3)
        eta = np.ascontiguousarray(eta, dtype=np.float64).reshape(self.n, 3)
        eta_dot = np.ascontiguousarray(eta_dot, dtype=np.float64).reshape(self.n, 3)
        dt = self.clock.step(t)
        if dt is None:  # the differentiator starts on the setpoint, at rest
            self.x1[:] = eta_d
            self.x2[:] = 0.0
            self.e2_0[:] = -eta_dot + self.gains.lam * wrap_pi(eta_d - eta)
            dt = 0.0
        g = self.gains
        res = (
            np.zeros((self.n, 3))
            if residual is None
            else np.ascontiguousarray(residual, dtype=np.float64).reshape(self.n, 3)
        )
        return attitude_rise(
            self.integral,
            self.e2_0,
            self.x1,
            self.x2,
            eta_d,
            eta,
            eta_dot,
            dt,
            self.td_r,
            g.lam,
            g.sigma,
            g.ks,
            g.beta,
            res,
        )
