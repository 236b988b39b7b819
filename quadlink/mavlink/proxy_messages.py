"""What the companion's proxy (``quadlink.mavlink.proxy``) makes of the messages it reads for
the companion itself: the client's SET_ATTITUDE_TARGET as an ``AttitudeSetpoint`` (in
quadlink's frames), the vehicle's HEARTBEAT as a ``VehicleStatus``, and the custom modes a
mode request asks for and the loss actions end in, PX4's and ArduPilot's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.model import frames

from . import modes
from .modes import AP_LAND, AP_LOITER, PX4_AUTO_MAIN, PX4_LAND_SUB, PX4_LOITER_SUB

Array = NDArray[np.float64]

_CUSTOM_MODE = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: the proxy keeps custom_mode only

_ATTITUDE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_THROTTLE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE


@dataclass(frozen=True)
class AttitudeSetpoint:
    """A SET_ATTITUDE_TARGET as the companion uses it.

    euler_enu_flu: roll, pitch, yaw [rad], ZYX, world ENU / body FLU (DESIGN.md s4).
    thrust: normalized 0..1 as sent (the vehicle's thrust curve maps it to newtons), or None
    when the sender set the throttle-ignore bit (the last thrust is kept).
    """

    euler_enu_flu: Array
    thrust: float | None


def attitude_setpoint_of(m: Any) -> AttitudeSetpoint | None:
    """SET_ATTITUDE_TARGET -> AttitudeSetpoint, or None if the companion cannot track it.

    Refused: a body-rate-only setpoint (attitude-ignore bit: the attitude RISE tracks
    angles), a quaternion not unit length within 1e-3 (ArduPilot's rule, DESIGN.md s8), a
    thrust outside 0..1 or not finite.
    """
    if int(m.type_mask) & _ATTITUDE_IGNORE:
        return None
    q = np.array([float(c) for c in m.q], dtype=np.float64)
    norm = math.sqrt(float(q @ q))
    if not (math.isfinite(norm) and abs(norm - 1.0) <= 1e-3):
        return None
    thrust: float | None = None
    if not int(m.type_mask) & _THROTTLE_IGNORE:
        thrust = float(m.thrust)
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            return None
    euler = np.array(frames.euler_enu_flu_of_q_ned_frd(q / norm))
    return AttitudeSetpoint(euler, thrust)


@dataclass(frozen=True)
class VehicleStatus:
    """The vehicle's HEARTBEAT, kept current by the mode changes it acknowledges."""

    sysid: int
    autopilot: int  # MAV_AUTOPILOT
    armed: bool
    custom_mode: int

    @property
    def px4(self) -> bool:
        return self.autopilot == mav.MAV_AUTOPILOT_PX4

    @property
    def offboard(self) -> bool:
        """In the mode that follows external setpoints: OFFBOARD (PX4), GUIDED (ArduPilot)."""
        return modes.follows_setpoints(self._autopilot, _CUSTOM_MODE, self.custom_mode)

    @property
    def mode_name(self) -> str:
        return modes.mode_name(self._autopilot, _CUSTOM_MODE, self.custom_mode)

    @property
    def _autopilot(self) -> str:
        return modes.PX4 if self.px4 else modes.ARDUPILOT


def _custom_mode_of(autopilot: int, main: float, sub: float) -> int | None:
    """The HEARTBEAT custom_mode a DO_SET_MODE (param2 main, param3 sub) asks for."""
    if not (math.isfinite(main) and 0 <= main < 256):
        return None
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        sub_i = int(sub) if math.isfinite(sub) and 0 <= sub < 256 else 0
        return int(main) << 16 | sub_i << 24
    return int(main)


def land_custom_mode(autopilot: int) -> int:
    """The custom_mode a vehicle reports while landing: AUTO.LAND (PX4), LAND (ArduPilot)."""
    return PX4_AUTO_MAIN << 16 | PX4_LAND_SUB << 24 if autopilot == mav.MAV_AUTOPILOT_PX4 else AP_LAND


def hold_custom_mode(autopilot: int) -> int:
    """The custom_mode of position hold: AUTO.LOITER (PX4), LOITER (ArduPilot)."""
    return PX4_AUTO_MAIN << 16 | PX4_LOITER_SUB << 24 if autopilot == mav.MAV_AUTOPILOT_PX4 else AP_LOITER
