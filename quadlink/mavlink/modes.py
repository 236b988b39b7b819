"""Flight-mode names from a HEARTBEAT, as PX4 and ArduPilot Copter (and their ground stations)
call them. PX4's custom_mode is main << 16 | sub << 24; ArduPilot Copter's is a plain number."""

from __future__ import annotations

PX4, ARDUPILOT = "px4", "ardupilot"
# The numbers quadlink sets and tests (the one table: session and proxy use these)
PX4_OFFBOARD_MAIN = 6
PX4_AUTO_MAIN = 4
PX4_TAKEOFF_SUB, PX4_LOITER_SUB, PX4_LAND_SUB = 2, 3, 6
AP_GUIDED, AP_LOITER, AP_LAND, AP_GUIDED_NOGPS = 4, 5, 9, 20
_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
_PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET"}
# Copter's flight modes (ArduCopter/mode.h): HEARTBEAT.custom_mode, and dataflash MODE.ModeNum.
COPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
_CUSTOM_MODE_ENABLED = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def mode_name(autopilot: str | None, base_mode: int, custom_mode: int) -> str:
    """``OFFBOARD``, ``AUTO.LOITER``, ``GUIDED``...; the number itself when it is not known."""
    if not base_mode & _CUSTOM_MODE_ENABLED:
        return "ARMED" if base_mode & 128 else "-"
    if autopilot == PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == PX4_AUTO_MAIN:
            return f"AUTO.{_PX4_AUTO.get(sub, str(sub))}"
        return _PX4_MAIN.get(main, str(main))
    if autopilot == ARDUPILOT:
        return COPTER_MODES.get(custom_mode, str(custom_mode))
    return str(custom_mode)


def follows_setpoints(autopilot: str | None, base_mode: int, custom_mode: int) -> bool:
    """In the mode that follows offboard setpoints: OFFBOARD (PX4), GUIDED[_NOGPS] (ArduPilot)."""
    if not base_mode & _CUSTOM_MODE_ENABLED:
        return False
    if autopilot == PX4:
        return (custom_mode >> 16) & 0xFF == PX4_OFFBOARD_MAIN
    return custom_mode in (AP_GUIDED, AP_GUIDED_NOGPS)


def follows_setpoints_name(mode: str) -> bool:
    """The same, from a mode's name (logs that carry names, not numbers)."""
    return mode in ("OFFBOARD", "GUIDED", "GUIDED_NOGPS")
