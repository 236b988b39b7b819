"""The time steps of a stateful law, from the caller's timestamps."""

from __future__ import annotations

# The longest step a law integrates in one go [s]. A gap in the telemetry (a dropout, a
# stalled loop: 0.49 s was seen) stepped at once multiplies every integrator's (RISE's
# integral, the ISMC adaptive term, the differentiator's Euler step) growth by the gap over
# one period: the differentiator goes unstable past 2/r-ish steps and the integrals jump by 25
# periods' worth of error. Beyond this the law's state is held for the rest of the gap. Five
# periods of the slowest outer loop a config may fly (50 Hz: DESIGN.md s6), far above any
# period the laws run at (the plant's 0.5 ms, the outer loop's 20 ms).
MAX_STEP_S = 0.1


class Clock:
    """``step(t)`` returns the time since the previous call [s], at most MAX_STEP_S, or None on
    the first call after construction or ``reset()``. Time going backwards is a caller's bug:
    refused."""

    def __init__(self, law: str, max_step_s: float = MAX_STEP_S) -> None:
        self.law = law
        self.max_step_s = max_step_s
        self._t: float | None = None

    def reset(self) -> None:
        self._t = None

    def step(self, t: float) -> float | None:
        prev, self._t = self._t, t
        if prev is None:
            return None
        if t < prev:
            self._t = prev
            raise ValueError(f"{self.law}: time went backwards: {prev} -> {t}")
        return min(t - prev, self.max_step_s)
