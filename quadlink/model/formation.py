"""Formation geometry: the desired offsets d_i(t) of the followers from the leader.

Offsets are in the leader's heading frame (x along its yaw, y to its left, z up), as the
body-frame distances of Eq. (53)-(54); the formation law rotates them by the leader's yaw.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class Formation(Protocol):
    @property
    def count(self) -> int: ...

    def offsets(self, t: Array) -> tuple[Array, Array]:
        """(d (T, count, 3), d_dot (T, count, 3)) at times t (T,)."""
        ...


@dataclass(frozen=True)
class RotatingPolygon:
    """Eq. (65): d_i(t) = [R sin(w t + 2 pi i / N), R cos(w t + 2 pi i / N), h], i = 1..N.

    The paper's rotating hexagon is N = 6, R = 6 m, w = 0.1 rad/s, h = 0.
    """

    count: int = 6
    radius: float = 6.0
    rate: float = 0.1
    height: float = 0.0

    def offsets(self, t: Array) -> tuple[Array, Array]:
        t = np.asarray(t, dtype=np.float64)
        phase = 2.0 * np.pi * np.arange(1, self.count + 1) / self.count
        ang = self.rate * t[:, None] + phase[None, :]
        d = np.empty((t.size, self.count, 3))
        d[..., 0] = self.radius * np.sin(ang)
        d[..., 1] = self.radius * np.cos(ang)
        d[..., 2] = self.height
        dd = np.empty_like(d)
        dd[..., 0] = self.radius * self.rate * np.cos(ang)
        dd[..., 1] = -self.radius * self.rate * np.sin(ang)
        dd[..., 2] = 0.0
        return d, dd


@dataclass(frozen=True)
class StaticOffsets:
    """Fixed offsets (count, 3) [m]."""

    points: tuple[tuple[float, float, float], ...]

    @property
    def count(self) -> int:
        return len(self.points)

    def offsets(self, t: Array) -> tuple[Array, Array]:
        t = np.asarray(t, dtype=np.float64)
        pts = np.asarray(self.points, dtype=np.float64).reshape(self.count, 3)
        d = np.broadcast_to(pts, (t.size, self.count, 3))
        return d.copy(), np.zeros((t.size, self.count, 3))


def offsets_in_world(offset: Array, leader_yaw: Array | float) -> Array:
    """Body-frame (leader heading) slot offsets (..., 3) [m] turned into the world frame by the
    leader's yaw (...,) [rad] (Eq. 53-54): where a slot is, relative to the leader."""
    off = np.asarray(offset, dtype=np.float64)
    c, s = np.cos(leader_yaw), np.sin(leader_yaw)
    return np.stack(
        [c * off[..., 0] - s * off[..., 1], s * off[..., 0] + c * off[..., 1], off[..., 2]], axis=-1
    )


def slot_positions(formation: Formation, leader_pos: Array, leader_yaw: float, t: float = 0.0) -> Array:
    """World positions (count, 3) of the formation's slots: Eq. (66) at t = 0."""
    d, _ = formation.offsets(np.array([t]))
    return np.asarray(leader_pos, dtype=np.float64) + offsets_in_world(d[0], leader_yaw)
