"""What ``quadlink replay`` rebuilt from a log, in the shape its figures and report take.

Frames and units as everywhere in quadlink: world ENU [m], ENU/FLU Euler ZYX [rad], SI.
Times are mission time [s] when the flight is known (a ``quadlink fly`` log, or a config that
says which vehicle leads), else the log's clock from its first record.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def _empty(*shape: int) -> Array:
    return np.zeros((0, *shape), dtype=np.float64)


@dataclass
class VehicleTrack:
    name: str
    role: str  # "leader", "follower", or "vehicle" when the log does not say
    sysid: int
    t: Array = field(default_factory=_empty)  # (m,) [s]
    pos_enu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) world [m]
    vel_enu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) [m/s]
    att_t: Array = field(default_factory=_empty)  # (a,) [s]
    euler: Array = field(default_factory=lambda: _empty(3))  # (a, 3) [rad]
    err_t: Array = field(default_factory=_empty)  # (k,) [s]
    err: Array = field(
        default_factory=lambda: _empty(3)
    )  # (k, 3) leader: xi_d - xi; follower: formation error [m]
    sp_t: Array = field(default_factory=_empty)  # (n,) [s] setpoints sent to it
    sp_euler: Array = field(default_factory=lambda: _empty(3))  # (n, 3) [rad]
    sp_thrust: Array = field(default_factory=_empty)  # (n,) normalized 0..1
    modes: list[tuple[float, str]] = field(default_factory=list)  # (t [s], mode) at each change


@dataclass
class Replay:
    title: str  # the log's file name(s)
    time_label: str  # "mission time [s]" or "log time [s]"
    vehicles: list[VehicleTrack]
    metrics: dict[str, Any]  # metrics.json's document
    problems: list[str] = field(default_factory=list)  # bad data found in the log, one line each


@dataclass
class WhatIfVehicle:
    """One vehicle's setpoints as flown and as re-computed with other gains, tick by tick."""

    name: str
    t: Array  # (m,) mission time [s]
    euler_flown: Array  # (m, 3) [rad]
    thrust_flown: Array  # (m,) normalized
    euler_new: Array  # (m, 3) [rad]
    thrust_new: Array  # (m,) normalized
