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
_TAU = np.linspace(0.0, 1.0, 201)
_JOIN_LONGEST_S = 120.0


def _quintic(tau: Array) -> tuple[Array, Array]:
    """(s, ds/dtau) of the rest-to-rest quintic at tau in [0, 1] (clipped outside)."""
    x = np.clip(tau, 0.0, 1.0)
    inside = ((tau > 0.0) & (tau < 1.0)).astype(np.float64)
    return 10 * x**3 - 15 * x**4 + 6 * x**5, (30 * x**2 - 60 * x**3 + 30 * x**4) * inside


def _hermite(tau: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
    """The quintic Hermite bases from (value, slope, 0 curvature) at 0 to rest at 1:
    (h0, h0', h0'', h1, h1', h1'') at tau, clipped to [0, 1]: h0 carries the start value,
    h1 the start slope."""
    x = np.clip(tau, 0.0, 1.0)
    h0 = 1 - 10 * x**3 + 15 * x**4 - 6 * x**5
    d0 = -30 * x**2 + 60 * x**3 - 30 * x**4
    dd0 = -60 * x + 180 * x**2 - 120 * x**3
    h1 = x - 6 * x**3 + 8 * x**4 - 3 * x**5
    d1 = 1 - 18 * x**2 + 32 * x**3 - 15 * x**4
    dd1 = -36 * x + 96 * x**2 - 60 * x**3
    return h0, d0, dd0, h1, d1, dd1


def travel_time(distance: float, speed_max: float, accel_max: float) -> float:
    """The shortest rest-to-rest quintic over distance with peak speed and acceleration
    within bounds [s]."""
    if distance <= 0.0:
        return 0.0
    return max(_PEAK_SPEED * distance / speed_max, math.sqrt(_PEAK_ACCEL * distance / accel_max))


@dataclass(frozen=True)
class Join:
    """A vehicle's start error offset_enu_m (3,) [m] and its rate rate_enu_m_s (3,) [m/s],
    taken away over duration_s [s] along a quintic that ends at rest (no step in position
    or in speed: a follower whose slot already moves starts with its slot's speed as error)."""

    offset_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration_s: float = 0.0
    rate_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def at(self, t: Array) -> tuple[Array, Array]:
        """(offset (T, 3), its rate (T, 3)) at mission times t (T,)."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        if self.duration_s <= 0.0:
            return np.zeros((t.size, 3)), np.zeros((t.size, 3))
        p0, v0, dur = np.asarray(self.offset_enu_m), np.asarray(self.rate_enu_m_s), self.duration_s
        h0, d0, _dd0, h1, d1, _dd1 = _hermite(t / dur)
        inside = ((t >= 0.0) & (t < dur)).astype(np.float64)[:, None]
        off = h0[:, None] * p0 + (h1 * dur)[:, None] * v0
        rate = (d0 / dur)[:, None] * p0 + d1[:, None] * v0
        return off, rate * inside


_BASES = _hermite(_TAU)  # the bases on a fixed grid: a join's peaks are sums of these, scaled


def _peaks(p0: Array, v0: Array, dur: float) -> tuple[float, float]:
    """(peak speed [m/s], peak acceleration [m/s^2]) of the join (p0, v0) over dur [s]."""
    _h0, d0, dd0, _h1, d1, dd1 = _BASES
    vel = (d0 / dur)[:, None] * p0 + d1[:, None] * v0
    acc = (dd0 / dur**2)[:, None] * p0 + (dd1 / dur)[:, None] * v0
    return float(np.linalg.norm(vel, axis=1).max()), float(np.linalg.norm(acc, axis=1).max())


def plan_join(
    offset_enu_m: Array,
    speed_max: float,
    accel_max: float,
    min_m: float,
    rate_enu_m_s: Array | None = None,
    min_m_s: float = 0.05,
) -> Join:
    """The shortest join for a start error and its rate whose speed and acceleration stay
    within bounds (a start already faster than speed_max keeps that speed as its bound);
    none below min_m [m] and min_m_s [m/s] (already where it should be, as it should move)."""
    off = np.asarray(offset_enu_m, dtype=np.float64)
    rate = np.zeros(3) if rate_enu_m_s is None else np.asarray(rate_enu_m_s, dtype=np.float64)
    dist, speed = float(np.linalg.norm(off)), float(np.linalg.norm(rate))
    if not (math.isfinite(dist) and math.isfinite(speed)) or (dist < min_m and speed < min_m_s):
        return Join()
    vec = (float(off[0]), float(off[1]), float(off[2]))
    if speed == 0.0:  # rest to rest: the quintic's peaks are known exactly
        return Join(vec, travel_time(dist, speed_max, accel_max))
    v_max = max(speed_max, speed) * (1 + 1e-9)

    def within(dur: float) -> bool:
        v, a = _peaks(off, rate, dur)
        return v <= v_max and a <= accel_max * (1 + 1e-9)

    # Longer is gentler (both peaks fall towards the start's own speed and zero): bisect on
    # the duration between a short one that breaks a bound and one that keeps both.
    lo, hi = 0.05, max(travel_time(dist, speed_max, accel_max), 0.1)
    while not within(hi) and hi < _JOIN_LONGEST_S:
        lo, hi = hi, hi * 2.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if within(mid) else (mid, hi)
    dur = min(hi, _JOIN_LONGEST_S)
    return Join(vec, dur, (float(rate[0]), float(rate[1]), float(rate[2])))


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
