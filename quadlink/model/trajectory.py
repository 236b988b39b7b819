"""Leader references with their derivatives, evaluated on arrays of times.

Each reference maps t (T,) [s] to a ``Reference`` of world-ENU position, velocity and
acceleration (T, 3) and yaw and yaw rate (T,). Kinds: ``line`` (the paper's climb, Eq. 64,
and hover as a line at rest), ``circle``, ``figure8`` and ``waypoints`` (rest-to-rest
quintic segments, so velocity and acceleration are continuous, as Remark 2 asks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class Reference(NamedTuple):
    pos: Array
    vel: Array
    acc: Array
    yaw: Array
    yaw_rate: Array


class Trajectory(Protocol):
    def __call__(self, t: Array) -> Reference: ...


def _const_yaw(t: Array, yaw: float) -> tuple[Array, Array]:
    return np.full(t.shape, yaw), np.zeros(t.shape)


@dataclass(frozen=True)
class Line:
    """start + velocity t: the paper's Y_d = [0, 0, 0.1 t, 0] (Eq. 64) with velocity (0, 0, 0.1)."""

    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.1)
    yaw: float = 0.0

    def __call__(self, t: Array) -> Reference:
        t = np.asarray(t, dtype=np.float64)
        v = np.asarray(self.velocity)
        pos = np.asarray(self.start) + t[:, None] * v
        yaw, yaw_rate = _const_yaw(t, self.yaw)
        return Reference(pos, np.broadcast_to(v, pos.shape).copy(), np.zeros_like(pos), yaw, yaw_rate)


@dataclass(frozen=True)
class Circle:
    """center + [r cos(w t), r sin(w t), climb_rate t], w = 2 pi / period [rad/s]."""

    center: tuple[float, float, float] = (0.0, 0.0, 1.0)
    radius: float = 2.0
    period: float = 20.0
    climb_rate: float = 0.0
    yaw: float = 0.0

    def __call__(self, t: Array) -> Reference:
        t = np.asarray(t, dtype=np.float64)
        w = 2.0 * np.pi / self.period
        c, s = np.cos(w * t), np.sin(w * t)
        r = self.radius
        pos = np.stack([r * c, r * s, self.climb_rate * t], axis=1) + np.asarray(self.center)
        vel = np.stack([-r * w * s, r * w * c, np.full(t.shape, self.climb_rate)], axis=1)
        acc = np.stack([-r * w * w * c, -r * w * w * s, np.zeros(t.shape)], axis=1)
        yaw, yaw_rate = _const_yaw(t, self.yaw)
        return Reference(pos, vel, acc, yaw, yaw_rate)


@dataclass(frozen=True)
class Figure8:
    """center + [a sin(w t), (a/2) sin(2 w t), 0]: a lemniscate through the center."""

    center: tuple[float, float, float] = (0.0, 0.0, 1.0)
    size: float = 3.0
    period: float = 30.0
    yaw: float = 0.0

    def __call__(self, t: Array) -> Reference:
        t = np.asarray(t, dtype=np.float64)
        w = 2.0 * np.pi / self.period
        a = self.size
        z = np.zeros(t.shape)
        pos = np.stack([a * np.sin(w * t), 0.5 * a * np.sin(2 * w * t), z], axis=1)
        vel = np.stack([a * w * np.cos(w * t), a * w * np.cos(2 * w * t), z], axis=1)
        acc = np.stack([-a * w * w * np.sin(w * t), -2 * a * w * w * np.sin(2 * w * t), z], axis=1)
        yaw, yaw_rate = _const_yaw(t, self.yaw)
        return Reference(pos + np.asarray(self.center), vel, acc, yaw, yaw_rate)


@dataclass(frozen=True)
class Waypoints:
    """Rest-to-rest minimum-jerk (quintic) segments through points at given times.

    points (K, 3) [m], times (K,) [s] strictly increasing; before the first time the
    reference sits at the first point, after the last at the last.
    """

    points: tuple[tuple[float, float, float], ...]
    times: tuple[float, ...]
    yaw: float = 0.0

    def __call__(self, t: Array) -> Reference:
        t = np.asarray(t, dtype=np.float64)
        pts = np.asarray(self.points, dtype=np.float64)
        tk = np.asarray(self.times, dtype=np.float64)
        seg = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
        t0, t1 = tk[seg], tk[seg + 1]
        dur = t1 - t0
        tau = np.clip((t - t0) / dur, 0.0, 1.0)
        inside = ((t >= t0) & (t <= t1)).astype(np.float64)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / dur * inside
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / dur**2 * inside
        delta = pts[seg + 1] - pts[seg]
        pos = pts[seg] + s[:, None] * delta
        yaw, yaw_rate = _const_yaw(t, self.yaw)
        return Reference(pos, ds[:, None] * delta, dds[:, None] * delta, yaw, yaw_rate)
