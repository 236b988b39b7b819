"""The attitude step test's own measurement (DESIGN.md s6): a step response read from telemetry.

Dead time: from the step to the first sample at 5 % of the step or more. Rise: 10 % to 90 % of
the step, each crossing interpolated between samples. Overshoot: beyond the step, as a fraction
of it. Within 10 %: from the step to the first sample after which every sample stays within
10 % of the step of its final value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np


class StepResponse(NamedTuple):
    dead_time_s: float
    rise_s: float
    overshoot: float  # fraction of the step
    within_10pct_s: float


def step_response(
    t: Sequence[float], y: Sequence[float], t_step: float, y0: float, y1: float
) -> StepResponse:
    """The step from y0 to y1 commanded at t_step, measured on the samples (t, y) after it
    (vehicle time, seconds; y in the step's unit)."""
    ts = np.asarray(t, dtype=np.float64)
    r = (np.asarray(y, dtype=np.float64) - y0) / (y1 - y0)
    after = ts >= t_step - 1e-9
    ts, r = ts[after], r[after]
    if len(ts) < 2:
        raise ValueError("no samples after the step")

    def crossing(level: float) -> float:
        k = int(np.argmax(r >= level))
        if r[k] < level:
            return math.nan
        if k == 0:
            return float(ts[0])
        return float(ts[k - 1] + (level - r[k - 1]) / (r[k] - r[k - 1]) * (ts[k] - ts[k - 1]))

    reached = np.nonzero(r >= 0.05)[0]
    dead = float(ts[reached[0]] - t_step) if len(reached) else math.nan
    rise = crossing(0.9) - crossing(0.1)
    outside = np.nonzero(np.abs(r - 1.0) > 0.1)[0]
    if not len(outside):
        settle = 0.0
    elif outside[-1] + 1 < len(ts):
        settle = float(ts[outside[-1] + 1] - t_step)
    else:
        settle = math.inf
    return StepResponse(dead, rise, max(0.0, float(r.max()) - 1.0), settle)
