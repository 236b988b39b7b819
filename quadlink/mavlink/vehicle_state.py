"""What a session knows of its vehicle: its newest HEARTBEAT and the newest of each stream."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from .codec import Attitude, Geodetic, Position


@dataclass
class Heartbeat:
    sysid: int
    compid: int
    autopilot: str  # px4 | ardupilot | other
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int
    wall: float

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass
class Telemetry:
    """The newest of each stream, and when (wall clock) each arrived."""

    position: Position | None = None
    attitude: Attitude | None = None
    position_wall: float = 0.0
    attitude_wall: float = 0.0
    global_position: Geodetic | None = None
    home: Geodetic | None = None
    battery_remaining: int | None = None  # %, -1 or None: not reported
    battery_voltage_v: float | None = None
    landed_state: int | None = None
    position_stamps: deque[int] = field(default_factory=lambda: deque(maxlen=512))  # 2 s at 250 Hz
    prearm_ok: bool | None = None  # SYS_STATUS's pre-arm check bit; None: not reported
    ekf_flags: int | None = None  # ArduPilot's EKF_STATUS_REPORT flags; None: not reported

    def position_rate_hz(self) -> float:
        """LOCAL_POSITION_NED's rate in the vehicle's own time (any speed-up, lockstep)."""
        s = self.position_stamps
        if len(s) < 5 or s[-1] <= s[0]:
            return 0.0
        return (len(s) - 1) * 1000.0 / (s[-1] - s[0])
