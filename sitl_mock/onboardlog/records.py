"""What is logged of one vehicle: a state sample and a status, in the autopilot's frames."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Sample:
    """One vehicle at one tick, in the autopilot's frames: what its estimator and controller
    would hand the logger."""

    t_us: int  # boot clock
    pos_ned: tuple[float, float, float]  # [m] from the local origin
    vel_ned: tuple[float, float, float]  # [m/s]
    euler_ned: tuple[float, float, float]  # roll, pitch, yaw [rad], NED/FRD
    quat: tuple[float, float, float, float]  # (w, x, y, z), body FRD -> world NED
    rates_frd: tuple[float, float, float]  # [rad/s]
    sp_euler_ned: tuple[float, float, float]  # the attitude setpoint it tracks [rad]
    sp_quat: tuple[float, float, float, float]
    sp_thrust: float  # normalized 0..1
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL


@dataclass(frozen=True)
class Status:
    t_us: int
    armed: bool
    mode: str  # sitl_mock's name (autopilot.Personality.modes)
    custom_mode: int
    failsafe: bool
