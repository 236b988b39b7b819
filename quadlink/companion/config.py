"""What ``quadlink companion`` takes: its links, its rate and gains, the vehicle's airframe
figures and what to do on setpoint loss, each checked with a message naming its option.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from quadlink.control.rise import RiseGains
from quadlink.errors import QuadlinkError

from .law import DEFAULT_INERTIA, DEFAULT_TORQUE_SCALE_RP, DEFAULT_TORQUE_SCALE_YAW, GAIN_SETS

Array = NDArray[np.float64]

MIN_RATE_HZ = 250.0  # the fastest telemetry stream a MAVLink vehicle gives (sitl_mock caps there)
MAX_RATE_HZ = 10_000.0

LOSS_ACTIONS = ("land", "hold", "none")


@dataclass(frozen=True)
class CompanionConfig:
    """Everything ``quadlink companion`` takes. Units: Hz, s, N m, kg m^2, normalized 0..1."""

    vehicle_url: str
    listen_url: str
    rate_hz: float = MIN_RATE_HZ
    gains_name: str = "companion-250hz"
    td_r: float | None = None  # None: the gain set's
    inertia: tuple[float, float, float] = DEFAULT_INERTIA
    torque_scale_rp: float = DEFAULT_TORQUE_SCALE_RP
    torque_scale_yaw: float = DEFAULT_TORQUE_SCALE_YAW
    hover_throttle: float = 0.5
    loss_timeout_s: float = 0.5
    hold_s: float = 1.0
    loss_action: str = "land"
    target_system: int | None = None
    quiet: bool = False

    def validate(self) -> None:
        """Raise QuadlinkError naming the option and what it expects."""

        def positive(option: str, value: float) -> None:
            if not (math.isfinite(value) and value > 0.0):
                raise QuadlinkError(f"{option}: expected a finite number > 0, got {value:g}")

        if not (math.isfinite(self.rate_hz) and MIN_RATE_HZ <= self.rate_hz <= MAX_RATE_HZ):
            raise QuadlinkError(
                f"--rate: expected a loop rate of {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz, got {self.rate_hz:g}"
            )
        if self.gains_name not in GAIN_SETS:
            raise QuadlinkError(f"--gains: expected one of {', '.join(GAIN_SETS)}, got {self.gains_name!r}")
        if self.td_r is not None:
            positive("--td-r", self.td_r)
        if len(self.inertia) != 3:
            raise QuadlinkError(f"--inertia: expected JX,JY,JZ in kg m^2, got {len(self.inertia)} values")
        for j in self.inertia:
            positive("--inertia", j)
        positive("--torque-scale-rp", self.torque_scale_rp)
        positive("--torque-scale-yaw", self.torque_scale_yaw)
        if not (math.isfinite(self.hover_throttle) and 0.0 < self.hover_throttle < 1.0):
            raise QuadlinkError(
                f"--hover-throttle: expected the normalized thrust that holds the vehicle's weight, "
                f"between 0 and 1, got {self.hover_throttle:g}"
            )
        positive("--loss-timeout", self.loss_timeout_s)
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0.0):
            raise QuadlinkError(f"--hold-s: expected a number of seconds >= 0, got {self.hold_s:g}")
        if self.loss_action not in LOSS_ACTIONS:
            raise QuadlinkError(
                f"--loss-action: expected one of {', '.join(LOSS_ACTIONS)}, got {self.loss_action!r}"
            )
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise QuadlinkError(f"--target-system: expected a system id 1-255, got {self.target_system}")

    @property
    def gains(self) -> RiseGains:
        return GAIN_SETS[self.gains_name][0]

    @property
    def td(self) -> float:
        return self.td_r if self.td_r is not None else GAIN_SETS[self.gains_name][1]

    @property
    def torque_scale_frd(self) -> Array:
        """N m per unit of normalized command, roll, pitch, yaw (FRD and FLU alike: scales)."""
        return np.array([self.torque_scale_rp, self.torque_scale_rp, self.torque_scale_yaw])
