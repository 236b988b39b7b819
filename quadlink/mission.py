"""The mission as flown: the reference turned to the heading the leader starts with, and the
path each vehicle joins its place by.

Vehicles do not start where the formation wants them: SITL boots facing north while a
reference may say east, a take-off ends a little off the reference, a follower may stand
metres from its slot. Asking for the difference as a step swings the formation at full tilt.
Instead:

* **Heading.** Without a configured yaw the reference holds the leader's heading at mission
  start; with one, the yaw turns to it from that heading along a quintic of bounded rate. The
  slots turn with the leader's measured yaw (Eq. 53-55), so they follow.
* **Join.** Each vehicle's desired position is its formation position plus a join offset,
  its start error, that decays to zero along a rest-to-rest quintic whose peak speed and
  acceleration are bounded: the error the laws see starts at zero instead of as a step.

Positions world ENU [m], times mission time [s], angles [rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .trajectory import Reference, Trajectory

Array = NDArray[np.float64]

# A quintic rest-to-rest profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 peaks at these
# multiples of (distance / duration) in speed and (distance / duration^2) in acceleration.
_PEAK_SPEED = 1.875
_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def _quintic(tau: Array) -> tuple[Array, Array]:
    """(s, ds/dtau) of the rest-to-rest quintic at tau in [0, 1] (clipped outside)."""
    x = np.clip(tau, 0.0, 1.0)
    inside = ((tau > 0.0) & (tau < 1.0)).astype(np.float64)
    return 10 * x**3 - 15 * x**4 + 6 * x**5, (30 * x**2 - 60 * x**3 + 30 * x**4) * inside


def travel_time(distance: float, speed_max: float, accel_max: float) -> float:
    """The shortest quintic over distance with peak speed and acceleration within bounds [s]."""
    if distance <= 0.0:
        return 0.0
    return max(_PEAK_SPEED * distance / speed_max, math.sqrt(_PEAK_ACCEL * distance / accel_max))


@dataclass(frozen=True)
class Join:
    """A vehicle's start error offset_enu_m (3,) [m], taken away over duration_s [s]."""

    offset_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration_s: float = 0.0

    def at(self, t: Array) -> tuple[Array, Array]:
        """(offset (T, 3), its rate (T, 3)) at mission times t (T,)."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        off = np.asarray(self.offset_enu_m, dtype=np.float64)
        if self.duration_s <= 0.0:
            return np.zeros((t.size, 3)), np.zeros((t.size, 3))
        s, ds = _quintic(t / self.duration_s)
        return (1.0 - s)[:, None] * off, (-ds / self.duration_s)[:, None] * off


def plan_join(offset_enu_m: Array, speed_max: float, accel_max: float, min_m: float) -> Join:
    """The join for a start error; none below min_m [m] (already where it should be)."""
    off = np.asarray(offset_enu_m, dtype=np.float64)
    dist = float(np.linalg.norm(off))
    if not math.isfinite(dist) or dist < min_m:
        return Join()
    return Join((float(off[0]), float(off[1]), float(off[2])), travel_time(dist, speed_max, accel_max))


@dataclass(frozen=True)
class Heading:
    """Yaw from start_rad to end_rad along a quintic whose peak rate is rate_max [rad/s]
    (the short way round); holds start_rad if end_rad is None."""

    start_rad: float
    end_rad: float | None = None
    rate_max: float = math.radians(15.0)

    @property
    def turn_rad(self) -> float:
        if self.end_rad is None:
            return 0.0
        return (self.end_rad - self.start_rad + math.pi) % (2.0 * math.pi) - math.pi

    @property
    def duration_s(self) -> float:
        return _PEAK_SPEED * abs(self.turn_rad) / self.rate_max if self.rate_max > 0 else 0.0

    def at(self, t: Array) -> tuple[Array, Array]:
        """(yaw (T,), yaw rate (T,)) at mission times t (T,)."""
        t = np.asarray(t, dtype=np.float64)
        turn, dur = self.turn_rad, self.duration_s
        if dur <= 0.0:
            return np.full(t.shape, self.start_rad), np.zeros(t.shape)
        s, ds = _quintic(t / dur)
        return self.start_rad + turn * s, turn * ds / dur


@dataclass(frozen=True)
class MissionReference:
    """The configured reference with the mission's heading and the leader's join: what the
    leader is asked to fly (a ``Trajectory``)."""

    base: Trajectory
    heading: Heading | None = None  # None: the base's own yaw
    join: Join = Join()

    def __call__(self, t: Array) -> Reference:
        t = np.asarray(t, dtype=np.float64)
        r = self.base(t)
        off, rate = self.join.at(t)
        pos, vel = r.pos + off, r.vel + rate
        if self.heading is None:
            return Reference(pos, vel, r.acc, r.yaw, r.yaw_rate)
        yaw, yaw_rate = self.heading.at(t)
        return Reference(pos, vel, r.acc, yaw, yaw_rate)
