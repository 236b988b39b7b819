"""The autopilot personalities, PX4 and ArduPilot: what differs between them (ids, mode
numbers, parameter tables with their bounds and integer types, the hover throttle, the version
reported, the setpoint latency and estimator delay of the autopilot path). The rules they fly
by are ``autopilot.Autopilot``'s, their attitude and thrust paths ``sitl_mock.attitude``'s.
"""

from __future__ import annotations

from typing import ClassVar

from .motors import ARDU_HOVER, PX4_HOVER

TAKEOFF_ALT = 2.5  # m, PX4's MIS_TAKEOFF_ALT


class Personality:
    """What differs between autopilots: ids, mode numbers, parameters, thrust semantics."""

    name = "px4"
    autopilot = 12  # MAV_AUTOPILOT_PX4
    true_hover = 0.5
    modes: ClassVar[dict[str, int]] = {}
    params: ClassVar[dict[str, float]] = {}
    bounds: ClassVar[dict[str, tuple[float, float]]] = {}
    int_params: ClassVar[frozenset[str]] = frozenset()
    sysid_param = "MAV_SYS_ID"
    version = 1 << 24 | 14 << 16  # reported in AUTOPILOT_VERSION: 1.14
    offboard = "OFFBOARD"
    hold = "AUTO.LOITER"
    land = "AUTO.LAND"
    takeoff = "AUTO.TAKEOFF"
    # The autopilot path (``attitude: autopilot``) only:
    setpoint_latency_s = 0.0
    estimator_delay_s = 0.0

    def mode_from_custom(self, custom_mode: int) -> str | None:
        for name, value in self.modes.items():
            if value == custom_mode:
                return name
        return None


class PX4(Personality):
    name = "px4"
    autopilot = 12
    true_hover = 0.5
    # custom_mode = main << 16 | sub << 24
    modes: ClassVar[dict[str, int]] = {
        "MANUAL": 1 << 16,
        "ALTCTL": 2 << 16,
        "POSCTL": 3 << 16,
        "AUTO.TAKEOFF": 4 << 16 | 2 << 24,
        "AUTO.LOITER": 4 << 16 | 3 << 24,
        "AUTO.RTL": 4 << 16 | 5 << 24,
        "AUTO.LAND": 4 << 16 | 6 << 24,
        "OFFBOARD": 6 << 16,
        "STABILIZED": 7 << 16,
    }
    params: ClassVar[dict[str, float]] = {
        "COM_OF_LOSS_T": 1.0,
        "COM_OBL_RC_ACT": 0.0,  # 0 position hold ... 4 land, 5 hold
        "MPC_THR_HOVER": 0.5,
        "MIS_TAKEOFF_ALT": TAKEOFF_ALT,
        "SYS_AUTOSTART": 10015.0,
        "MAV_SYS_ID": 1.0,
    }
    bounds: ClassVar[dict[str, tuple[float, float]]] = {
        "COM_OF_LOSS_T": (0.0, 60.0),
        "COM_OBL_RC_ACT": (0.0, 5.0),
        "MPC_THR_HOVER": (0.1, 0.8),
        "MIS_TAKEOFF_ALT": (0.0, 100.0),
        "SYS_AUTOSTART": (0.0, 9999999.0),
        "MAV_SYS_ID": (1.0, 250.0),
    }
    int_params: ClassVar[frozenset[str]] = frozenset({"COM_OBL_RC_ACT", "SYS_AUTOSTART", "MAV_SYS_ID"})
    # Chosen with the step test (DESIGN.md s6: 80-96 ms of dead time on real PX4 SIH): PX4's
    # controllers, SIH's motor lag and filters account for about 45 ms of it on this airframe.
    setpoint_latency_s = 0.044
    estimator_delay_s = 0.004  # EKF2's output predictor: the attitude a sample behind


class ArduPilot(Personality):
    name = "ardupilot"
    autopilot = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
    true_hover = 0.36
    modes: ClassVar[dict[str, int]] = {
        "STABILIZE": 0,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "LAND": 9,
        "BRAKE": 17,
        "GUIDED_NOGPS": 20,
    }
    params: ClassVar[dict[str, float]] = {
        "GUID_OPTIONS": 0.0,
        "GUID_TIMEOUT": 3.0,
        "MOT_THST_HOVER": 0.39,
        "PILOT_SPEED_UP": 250.0,  # cm/s
        "WPNAV_SPEED_UP": 250.0,
        "SYSID_THISMAV": 1.0,
    }
    bounds: ClassVar[dict[str, tuple[float, float]]] = {
        "GUID_OPTIONS": (0.0, 255.0),
        "GUID_TIMEOUT": (0.1, 5.0),
        "MOT_THST_HOVER": (0.125, 0.6875),
        "PILOT_SPEED_UP": (50.0, 500.0),
        "WPNAV_SPEED_UP": (10.0, 1000.0),
        "SYSID_THISMAV": (1.0, 255.0),
    }
    int_params: ClassVar[frozenset[str]] = frozenset(
        {"GUID_OPTIONS", "PILOT_SPEED_UP", "WPNAV_SPEED_UP", "SYSID_THISMAV"}
    )
    sysid_param = "SYSID_THISMAV"
    version = 4 << 24 | 5 << 16  # Copter 4.5
    # Copter's input shaping, attitude and rate loops and the motors (sitl_mock.motors) account
    # for the whole of the 60-80 ms dead time real Copter SITL shows: no latency of its own.
    setpoint_latency_s = 0.0
    estimator_delay_s = 0.004  # EKF3's output predictor: the attitude a sample behind
    offboard = "GUIDED"
    hold = "LOITER"
    land = "LAND"
    takeoff = "GUIDED"


PERSONALITIES: dict[str, type[Personality]] = {"px4": PX4, "ardupilot": ArduPilot}


def true_hover(personality: str, attitude: str) -> float:
    """The throttle a vehicle of this personality really hovers at on this attitude path: the
    calibration a client of an embedded fleet may take as known (the simulator is its own)."""
    if attitude == "autopilot":
        return ARDU_HOVER if personality == "ardupilot" else PX4_HOVER
    return PERSONALITIES[personality].true_hover
