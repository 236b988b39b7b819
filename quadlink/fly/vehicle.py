"""One vehicle as the flight loop sees it: its session, where its origin is in the world,
its thrust profile, its outer loop, and what has happened to it."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import VehicleConfig

from ..control.gain_rule import ResponseModel
from ..mavlink.codec import ThrustProfile
from ..mavlink.session import Session
from .clock import FleetClock, fleet_time_s
from .control import BiasObserver, Command, Kinematics, OuterLoop
from .identify import Identification
from .states import LOST, WAITING
from .verdict import ToleranceWatch

Array = NDArray[np.float64]


@dataclass
class Event:
    t_mission_s: float
    vehicle: str
    what: str
    fails: bool = True  # the flight did not go as it should (a refused packet alone does not)
    loop_s: float | None = None  # the flight loop's own clock (FlightIO.alive_s) when it happened


@dataclass
class FlightVehicle:
    index: int
    cfg: VehicleConfig
    session: Session
    profile: ThrustProfile | None = None
    origin_enu: Array | None = None  # world position of its local origin
    loop: OuterLoop | None = None
    state: str = WAITING
    clock_offset_ms: float = 0.0  # its clock minus the leader's
    offset_samples: list[float] = field(default_factory=list)
    kin: Kinematics | None = None  # newest reported state (mission time)
    kin_stamp_ms: int = -1  # the vehicle-clock stamp of kin
    stream_first_ms: int = -1  # the unbroken stream of answers before offboard: first stamp
    stream_last_ms: int = -1
    offboard_seen: bool = False  # a heartbeat has shown offboard since we switched it
    last_command: Command | None = None
    # (mission time the setpoint starts to act, world acceleration it asks for), oldest first
    schedule: deque[tuple[float, Array]] = field(default_factory=lambda: deque(maxlen=32))
    bias: BiasObserver = field(default_factory=BiasObserver)
    last_stamp_ms: int = -1
    last_thrust_norm: float = 0.0
    clamps: int = 0
    lags: list[float] = field(default_factory=list)  # the loop delay [s] each mission tick used
    ticks: int = 0
    lost_at_s: float | None = None
    back_wall: float | None = None  # wall time its telemetry came back after a loss
    pending_since: float | None = None  # wall time a tick began waiting for the leader
    watch: ToleranceWatch | None = None  # its error against its tolerance (the verdict)
    ident: Identification | None = None  # attitude.identify: its test after the take-off
    armed_by_us: bool = False  # quadlink armed it: it is told to land at the end, whatever happened
    taken_over: bool = False  # it left our mode with its link healthy (a pilot): never commanded
    rx_alive_s: float = 0.0  # FlightIO.alive_s when its newest telemetry arrived
    land_at_s: float | None = None  # held by a failsafe: land at this mission time
    identified: ResponseModel | None = None  # ... and what it measured
    reboot_handled: bool = False  # its reboot has been reported and acted on
    rebased: int = 0  # the session's position reboots its clock offset was rebased for

    @property
    def name(self) -> str:
        return self.cfg.name

    @property
    def role(self) -> str:
        return self.cfg.role

    @property
    def slot(self) -> int:
        return self.index - 1  # followers are in formation-slot order after the leader

    def fleet_time_s(self, stamp_ms: float) -> float:
        return fleet_time_s(stamp_ms, self.clock_offset_ms)

    def world_position(self) -> Array | None:
        p = self.session.telemetry.position
        if p is None or self.origin_enu is None:
            return None
        return self.origin_enu + p.pos_local_enu

    def tilt_rad(self) -> float:
        a = self.session.telemetry.attitude
        if a is None:
            return math.nan
        return math.acos(max(-1.0, min(1.0, math.cos(a.euler_enu_flu[0]) * math.cos(a.euler_enu_flu[1]))))


def flight_order(vehicles: Sequence[VehicleConfig]) -> list[VehicleConfig]:
    """The flight's order of its vehicles: the leader first (index 0), then the followers in
    formation-slot order (the config's)."""
    return [v for v in vehicles if v.role == "leader"] + [v for v in vehicles if v.role != "leader"]


def mission_now(clock: FleetClock, vehicles: list[FlightVehicle]) -> float | None:
    """The mission's time now: the newest tick of the vehicles not lost (``FleetClock.now``)."""
    return clock.now(v.kin.t for v in vehicles if v.state != LOST and v.kin is not None)
