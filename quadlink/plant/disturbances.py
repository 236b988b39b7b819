"""The paper's disturbances, Eq. (67) and (68), plus wind and mass/inertia mismatch.

    d_xi  = A_step           for t > t_step, else 0            [N]     (on the leader)
    d_eta = A_tau (sin(t + t_phase) + cos(t + t_phase))          [N m]   (on the leader)
    d_F   = A_pulse sum_c exp(-(t - c)^2 / (2 w^2))             [m/s^2] (on the followers)

Each scalar of the paper acts on all three axes; per-vehicle amplitude vectors (n, 3) choose
the axes (a real gust is horizontal) and who gets which load.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..control import kernel

Array = NDArray[np.float64]


class Loads(NamedTuple):
    """Batched disturbance parameters for a fleet of n."""

    step_time: float  # s
    step_amp: Array  # (n, 3) N
    torque_phase: float  # s
    torque_amp: Array  # (n, 3) N m
    pulse_centers: Array  # (m,) s
    pulse_width: float  # s
    pulse_amp: Array  # (n, 3) m/s^2
    wind: Array  # (n, 3) m/s, world ENU


@kernel
def load_factors(t: float, d: Loads) -> tuple[float, float, float]:
    """The loads' time shapes at t [s]: (step 0/1, sin + cos, sum of pulses); each load is its
    per-vehicle amplitude times its shape."""
    step = 1.0 if t > d.step_time else 0.0
    wave = np.sin(t + d.torque_phase) + np.cos(t + d.torque_phase)
    pulse = 0.0
    for c in d.pulse_centers:
        pulse += np.exp(-0.5 * ((t - c) / d.pulse_width) ** 2)
    return step, wave, pulse


@kernel
def loads_at(t: float, d: Loads) -> tuple[Array, Array, Array]:
    """(force [N], torque [N m], acceleration [m/s^2]), each (n, 3), at time t [s]."""
    step, wave, pulse = load_factors(t, d)
    return d.step_amp * step, d.torque_amp * wave, d.pulse_amp * pulse
