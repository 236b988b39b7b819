"""When a simulated vehicle's estimate is valid, and what it sends and allows before that.

Measured on real SITL (DESIGN.md s8): ArduPilot sends no LOCAL_POSITION_NED, GLOBAL_POSITION_INT
or HOME_POSITION until its EKF has an origin, 35-40 s after boot, and EKF_STATUS_REPORT all
along; PX4 SIH streams LOCAL_POSITION_NED (and GLOBAL_POSITION_INT) from about 1 s, before its
estimate is valid, HOME_POSITION from about 3 s and sets its SYS_STATUS pre-arm bit at about 5 s.
Both refuse to arm until then. Pure decisions on simulated time; the fleet asks them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

ARDUPILOT_READY_S = 38.0  # EKF origin 35-40 s after boot
PX4_READY_S = 5.0  # the pre-arm bit
PX4_POSITION_FROM_S = 1.0  # local (and global) position stream, not yet valid
PX4_HOME_FROM_S = 3.0

# Gated messages: the vehicle sends none of them (streamed or requested) before ``gate_s``.
_POSITION = ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")

# EKF_STATUS_REPORT.flags
EKF_ATTITUDE_ONLY = mav.EKF_ATTITUDE
EKF_ALL_GOOD = (
    mav.EKF_ATTITUDE
    | mav.EKF_VELOCITY_HORIZ
    | mav.EKF_VELOCITY_VERT
    | mav.EKF_POS_HORIZ_REL
    | mav.EKF_POS_HORIZ_ABS
    | mav.EKF_POS_VERT_ABS
    | mav.EKF_PRED_POS_HORIZ_REL
    | mav.EKF_PRED_POS_HORIZ_ABS
)  # 831, what a healthy Copter EKF3 reports

# What each autopilot says when asked to arm before its estimate is valid.
PX4_ARM_DENIED = "Arming denied: Resolve system health failures first"
ARDUPILOT_ARM_DENIED = "PreArm: Need Position Estimate"


@dataclass(frozen=True)
class Readiness:
    """A vehicle's readiness schedule, in simulated seconds since boot."""

    personality: str
    ready_s: float

    @staticmethod
    def of(personality: str, ready_after_s: float | None) -> Readiness:
        if ready_after_s is None:
            ready_after_s = ARDUPILOT_READY_S if personality == "ardupilot" else PX4_READY_S
        if not (math.isfinite(ready_after_s) and ready_after_s >= 0.0):
            raise ValueError(f"ready_after_s: expected seconds >= 0, got {ready_after_s!r}")
        return Readiness(personality, float(ready_after_s))

    def ready(self, t: float) -> bool:
        return t >= self.ready_s - 1e-9

    def gate_s(self, name: str) -> float:
        """From when the vehicle sends ``name`` (0: always)."""
        if self.personality == "ardupilot":
            return self.ready_s if name in (*_POSITION, "HOME_POSITION") else 0.0
        if name in _POSITION:
            return min(PX4_POSITION_FROM_S, self.ready_s)
        if name == "HOME_POSITION":
            return min(PX4_HOME_FROM_S, self.ready_s)
        return 0.0

    def sends(self, name: str, t: float) -> bool:
        return t >= self.gate_s(name) - 1e-9

    def health_bits(self, t: float) -> int:
        """SYS_STATUS sensors health: the pre-arm bit only once ready."""
        bits = 0b1111111
        return bits | mav.MAV_SYS_STATUS_PREARM_CHECK if self.ready(t) else bits

    def ekf_flags(self, t: float) -> int:
        return EKF_ALL_GOOD if self.ready(t) else EKF_ATTITUDE_ONLY

    def arm_denied_text(self) -> str:
        return ARDUPILOT_ARM_DENIED if self.personality == "ardupilot" else PX4_ARM_DENIED
