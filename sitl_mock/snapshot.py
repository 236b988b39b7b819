"""What the fleet reports at one tick, frozen: the records its readers take instead of the
fleet itself (the onboard logs read nothing else).

A ``FleetSnapshot`` is built after the tick's physics step, before its telemetry is sent: the
status texts in it are the ones that telemetry is about to send. The reported state (each
vehicle's kinematics, setpoints and position on the globe) is in it only when asked for: it
costs a conversion per vehicle, and the onboard logs sample the state on every few ticks only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple


class Kinematics(NamedTuple):
    """What the vehicle's estimator reports, in MAVLink's frames (NED from its local origin,
    body FRD), noise and estimator delay included: what its telemetry says this tick."""

    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    euler: tuple[float, float, float]
    rates_frd: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    pos_enu: tuple[float, float, float]


@dataclass(frozen=True)
class Reported:
    """One vehicle's state as reported this tick."""

    kinematics: Kinematics
    sp_eta: tuple[float, float, float]  # the attitude setpoint it tracks, Euler ZYX, ENU/FLU [rad]
    throttle: float  # the normalized thrust it is asked for (not clamped to 1)
    geodetic: tuple[int, int, float]  # lat, lon [1e-7 deg], alt AMSL [m] of kinematics.pos_enu


@dataclass(frozen=True)
class VehicleSnapshot:
    """One vehicle's autopilot at the end of a tick."""

    sysid: int
    personality: str  # px4 | ardupilot
    int_params: frozenset[str]  # the parameters its autopilot types as integers
    params: Mapping[str, float]  # a read-only copy
    armed: bool
    mode: str  # sitl_mock's mode name (autopilot.Personality.modes)
    custom_mode: int
    failsafe: str  # "" when none
    texts: tuple[tuple[int, str], ...]  # (severity, text): the STATUSTEXTs of this tick
    home: tuple[int, int, float]  # lat, lon [1e-7 deg], alt AMSL [m] of its local origin
    reported: Reported | None  # None unless the snapshot was asked for the state


@dataclass(frozen=True)
class FleetSnapshot:
    t: float  # simulated time [s]
    ticks: int  # telemetry ticks since boot
    vehicles: tuple[VehicleSnapshot, ...]
