"""Stability of the sampled attitude RISE against its loop rate (DESIGN.md s6).

Pure numpy, no I/O: the law of ``quadlink.control.attitude`` as a discrete loop per axis,
sampled at a rate and its torque applied on time or a tick late, and the checks a loop's
gains must pass before it runs (``quadlink companion`` refuses gains that fail them).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .attitude import sampled_gain_ratio
from .rise import RiseGains

Array = NDArray[np.float64]


def closed_loop_radius(gains: RiseGains, inertia: Array, rate_hz: float, delay_ticks: int) -> Array:
    """Spectral radius (3,) per axis of the sampled attitude RISE around a constant setpoint.

    Per axis, the plant J eta'' = tau (angular drag left out: a real airframe's is unknown, and
    drag only helps) under a zero-order hold of dt = 1 / rate_hz, the law linearized
    (tanh e2 ~ e2) with its integral stepped as ``rise_step`` steps it, and the torque applied
    ``delay_ticks`` ticks late. Below 1: stable.
    """
    dt = 1.0 / rate_hz
    out = np.empty(3)
    for i in range(3):
        J = float(inertia[i])
        k1 = float(gains.ks[i]) + 1.0
        lam = float(gains.lam[i])
        c = k1 * float(gains.sigma[i]) + float(gains.beta[i])
        ad = np.array([[1.0, dt], [0.0, 1.0]])
        bd = np.array([dt * dt / 2.0, dt]) / J
        s = np.array([lam, 1.0])  # -e2 = eta_dot + lam eta
        n = 3 + delay_ticks  # eta, eta_dot, integral, torques in flight
        m = np.zeros((n, n))
        u_row = np.zeros(n)  # u_k = -(k1 + dt c) s.x_k + I_{k-1}
        u_row[:2] = -(k1 + dt * c) * s
        u_row[2] = 1.0
        m[2, :2] = -dt * c * s
        m[2, 2] = 1.0
        if delay_ticks == 0:
            m[:2, :] = np.outer(bd, u_row)
            m[:2, :2] += ad
        else:
            m[:2, :2] = ad
            m[:2, n - 1] = bd  # the oldest torque in flight is the one applied
            m[3, :] = u_row
            for j in range(4, n):
                m[j, j - 1] = 1.0
        out[i] = float(np.max(np.abs(np.linalg.eigvals(m))))
    return out


def gains_stable(gains: RiseGains, inertia: Array, rate_hz: float) -> bool:
    """Stable at rate_hz on time and with one tick of link delay, and the rate feedback's
    sampled ratio below 1 (the limit with that delay; 2 without)."""
    ratio = sampled_gain_ratio(gains.ks, inertia, rate_hz)
    if not np.all(ratio < 1.0):
        return False
    return all(np.all(closed_loop_radius(gains, inertia, rate_hz, d) < 1.0) for d in (0, 1))


def min_stable_rate(gains: RiseGains, inertia: Array) -> float | None:
    """The lowest rate [Hz, rounded up to 10] at which ``gains_stable``; None above 100 kHz."""
    rate = float(np.max((np.asarray(gains.ks) + 1.0) / np.asarray(inertia)))  # the ratio's limit
    while rate <= 100_000.0:
        if gains_stable(gains, inertia, rate):
            return float(np.ceil(rate / 10.0)) * 10.0
        rate *= 1.02
    return None
