"""The telemetry streams a vehicle sends: their default rates and their MAVLink message ids."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

MAX_RATE_HZ = 250.0

# Default streams [Hz], close to what PX4 SITL's onboard link and ArduPilot SITL send.
DEFAULT_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "HOME_POSITION": 0.5,
}
# ArduPilot's own streams on top (EKF_STATUS_REPORT is in its EXTRA3 group, 1 Hz in SITL).
ARDUPILOT_RATES = {"EKF_STATUS_REPORT": 1.0}
MSG_IDS = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in (*DEFAULT_RATES, *ARDUPILOT_RATES)}
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}
