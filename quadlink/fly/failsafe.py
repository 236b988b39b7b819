"""The flight's failsafe decisions, as pure functions of what is known: no bad setpoint is
sent, a diverging vehicle is held, and every vehicle quadlink armed is told to land.

* ``setpoint_problem``: the last line before a SET_ATTITUDE_TARGET leaves. A non-finite or
  out-of-range command is never sent: the vehicle gets a level setpoint at hover thrust and
  the flight's failsafe.
* ``divergence``: an error, a speed or a height beyond the config's bounds while flying our
  setpoints: the controllers have lost the vehicle (or a link lies), so it is held, then landed.
* ``predicted``: where a lost vehicle may be by now (its last report carried on at its last
  velocity, for a while), for the separation watch.
* ``landing_targets``: at the end, who must be told to land: every vehicle quadlink armed and
  no pilot took over, lost or not (a link may come back), until it is seen disarmed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

TILT_SLACK_RAD = math.radians(1.0)  # the inverter's limits, plus rounding
LOST_DRIFT_S = 2.0  # a lost vehicle is carried on at its last velocity for this long at most


def setpoint_problem(eta_enu_flu: Array, thrust_norm: float, tilt_max_rad: float) -> str:
    """Why an attitude + thrust setpoint must not be sent, or ""."""
    if not (np.all(np.isfinite(eta_enu_flu)) and math.isfinite(thrust_norm)):
        return "a non-finite setpoint"
    if not 0.0 <= thrust_norm <= 1.0:
        return f"thrust {thrust_norm:g} outside 0..1"
    tilt = math.acos(max(-1.0, min(1.0, math.cos(eta_enu_flu[0]) * math.cos(eta_enu_flu[1]))))
    if tilt > min(tilt_max_rad, math.pi / 2) + TILT_SLACK_RAD:
        return f"a tilt of {math.degrees(tilt):.0f} deg past the limit"
    return ""


@dataclass(frozen=True)
class Bounds:
    """What a vehicle flying our setpoints may not exceed (``limits`` in the config)."""

    error_m: float  # against where it should be
    speed_m_s: float
    altitude_m: float  # above the world origin


def divergence(pos: Array, vel: Array, error_m: float, b: Bounds) -> str:
    """Why a vehicle is diverging, or ""."""
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        return "its state is not finite"
    if math.isfinite(error_m) and error_m > b.error_m:
        return f"an error of {error_m:.1f} m (limit {b.error_m:g} m)"
    speed = float(np.linalg.norm(vel))
    if speed > b.speed_m_s:
        return f"a speed of {speed:.1f} m/s (limit {b.speed_m_s:g} m/s)"
    if pos[2] > b.altitude_m:
        return f"{pos[2]:.1f} m high (limit {b.altitude_m:g} m)"
    return ""


def predicted(pos: Array, vel: Array, age_s: float) -> Array:
    """A lost vehicle's position carried on at its last velocity (for LOST_DRIFT_S at most)."""
    return np.asarray(pos + vel * min(max(age_s, 0.0), LOST_DRIFT_S))


@dataclass(frozen=True)
class Landing:
    """One vehicle at the end of the flight, as the landing decisions see it."""

    name: str
    armed_by_us: bool  # quadlink armed it (or took it over armed, in the air)
    taken_over: bool  # a pilot (or its own autopilot, link healthy) left our mode: never commanded
    confirmed_disarmed: bool  # its newest heartbeats all say disarmed
    lost: bool  # no telemetry now


def landing_targets(vehicles: list[Landing]) -> list[str]:
    """Who is still to be told to land: armed by us, not taken over, not yet seen disarmed."""
    return [v.name for v in vehicles if v.armed_by_us and not v.taken_over and not v.confirmed_disarmed]


def landing_done(vehicles: list[Landing], waited_s: float, lost_wait_s: float) -> bool:
    """Stop waiting: every target seen disarmed, or only lost ones left for lost_wait_s."""
    left = [v for v in vehicles if v.name in landing_targets(vehicles)]
    return not left or (all(v.lost for v in left) and waited_s >= lost_wait_s)
