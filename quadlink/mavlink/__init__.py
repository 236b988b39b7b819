"""Everything that touches pymavlink: connections, the codec between MAVLink messages and
quadlink's typed state and setpoints, and the per-vehicle session (heartbeat, commands,
parameters, streams, PX4 and ArduPilot behaviours)."""

import os

# MAVLink 2 from the first packet (signing, and the extension fields PX4 and ArduPilot send).
os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["mav"]
