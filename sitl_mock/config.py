"""What a fleet is built from (``FleetConfig``), and where its vehicles' ports are."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import Airframe

from .faults import Faults
from .streams import MAX_RATE_HZ

ATTITUDE_PATHS = ("autopilot", "companion")


@dataclass
class FleetConfig:
    n: int = 1
    personality: str = "px4"
    speedup: float = 1.0
    base_port: int | None = None  # 14540 (px4) or 5760 (ardupilot) when None
    host: str = "127.0.0.1"
    signing_key: bytes | None = None
    faults: list[tuple[Faults, Faults]] | None = None  # (up, down) per vehicle
    lockstep: bool = False
    lockstep_hz: float = 50.0
    lockstep_timeout_s: float = 1.0
    physics_hz: float = 2000.0
    tick_hz: float = MAX_RATE_HZ
    # autopilot: each vehicle flies its autopilot's own attitude and thrust path (sitl_mock.attitude);
    # companion: the companion loop a vehicle carrying quadlink hosts (``companion`` picks it)
    attitude: str = "autopilot"
    companion: str = "rise"  # rise | stock
    td_r: float = 20.0
    spawn_enu: np.ndarray | None = None  # (n, 3); default: a row 3 m apart
    yaw_enu: np.ndarray | None = None  # (n,) rad, ENU; NaN entries (or None): heading_deg
    heading_deg: float = 0.0  # compass, 0 = north (as SITL boots), for every vehicle yaw_enu leaves open
    ready_after_s: float | None = (
        None  # estimate valid after [s]; None: the personality's (sitl_mock.readiness)
    )
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    loads: Loads | None = None
    loads_start: str = "boot"  # boot | offboard: the loads' clock starts when the whole fleet is offboard
    noise_pos_m: float = 0.0
    noise_att_rad: float = 0.0
    seed: int = 1
    airframe: Airframe = field(default_factory=Airframe)
    # The mass the motors' thrust curve hovers at the hover throttle (None: the airframe's): a
    # vehicle carrying an unknown payload is heavier than it was calibrated for.
    calibrated_mass_kg: float | None = None
    onboard_log: str | None = None  # folder for each vehicle's onboard log (sitl_mock.onboardlog)

    def gcs_port(self) -> int:
        """Where every PX4 vehicle's ground-station link sends: P + 10 (PX4 SITL's 14550). With
        more than 10 vehicles that is vehicle 10's offboard port (as on real PX4 SITL), so the
        ground station moves past the listen range."""
        base = self.base_port or 14540
        return base + 10 if self.n <= 10 else base + 2 * max(40, self.n)

    def endpoint_ports(self, i: int) -> tuple[int, int]:
        """(vehicle listens, vehicle sends to) for PX4; (tcp port, 0) for ArduPilot."""
        if self.personality == "ardupilot":
            return (self.base_port or 5760) + 10 * i, 0
        # PX4 SITL listens 40 ports above where it sends; above 40 vehicles the two ranges
        # would overlap, so the listen range moves up to start after the last send port.
        base = self.base_port or 14540
        return base + max(40, self.n) + i, base + i
