"""The time steps of a stateful law, from the caller's timestamps."""

from __future__ import annotations


class Clock:
    """``step(t)`` returns the time since the previous call [s], or None on the first call
    after construction or ``reset()``. Time going backwards is a caller's bug: refused."""

    def __init__(self, law: str) -> None:
        self.law = law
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
        return t - prev
