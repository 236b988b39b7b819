"""MAVLink messages <-> quadlink's typed telemetry and setpoints (DESIGN.md s3, s4).

Telemetry comes in NED/FRD from each vehicle's own origin; it leaves here in ENU/FLU, still
relative to that origin (``flight.world`` puts it in the fleet's world frame). Setpoints
leave as SET_ATTITUDE_TARGET: q rotates LOCAL_NED into BODY_FRD, thrust normalized 0..1
through the vehicle's thrust profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.model import frames

Array = NDArray[np.float64]

# SET_ATTITUDE_TARGET type_mask: body rates ignored, attitude and thrust used.
ATTITUDE_AND_THRUST = (
    mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
SIGNALS_NAME = "ql_ctl"  # DEBUG_FLOAT_ARRAY.name of the controller's signals
SIGNAL_FIELDS = (
    "t_mission_s",
    "e_x_m",
    "e_y_m",
    "e_z_m",
    "e_dot_x_m_s",
    "e_dot_y_m_s",
    "e_dot_z_m_s",
    "int_x",
    "int_y",
    "int_z",
    "res_x",
    "res_y",
    "res_z",
    "v_x_n",
    "v_y_n",
    "v_z_n",
    "u_n",
    "roll_d_rad",
    "pitch_d_rad",
    "yaw_d_rad",
    "thrust_norm",
    "flags",
    "horizon_s",
    "pos_x_m",
    "pos_y_m",
    "pos_z_m",
    "des_x_m",
    "des_y_m",
    "des_z_m",
    "horizon_lo_s",  # horizon_s - float32(horizon_s): the horizon to float64, for the what-if
)
WORLD_NAME = "ql_world"  # DEBUG_FLOAT_ARRAY.name of a vehicle's world placement (mission start)
WORLD_FIELDS = (
    "origin_x_m",
    "origin_y_m",
    "origin_z_m",
    "clock_offset_ms",
    "t0_ms",
    "hover_throttle",
    "weight_n",
    # the mission plan (quadlink.model.mission): its join path, and for the leader the heading; a log
    # from before the plan holds zeros here, which is no join and the reference's own yaw
    "join_x_m",
    "join_y_m",
    "join_z_m",
    "join_s",
    "yaw_start_rad",  # NaN: the reference's own yaw
    "yaw_end_rad",  # NaN: the start heading held
    "yaw_rate_rad_s",
    "join_vx_m_s",
    "join_vy_m_s",
    "join_vz_m_s",
    "frame_yaw_rad",  # the slots' frame (quadlink.fly.plan) ...
    "frame_given",  # ... 1: logged (before it, 0: the leader's measured yaw was the frame)
)


@dataclass(frozen=True)
class Position:
    """LOCAL_POSITION_NED, in ENU from the vehicle's origin."""

    stamp_ms: int
    pos_local_enu: Array  # (3,) m
    vel_enu: Array  # (3,) m/s


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE_QUATERNION or ATTITUDE, as ENU/FLU ZYX angles and their rates."""

    stamp_ms: int
    euler_enu_flu: Array  # (3,) roll, pitch, yaw [rad]
    euler_rates: Array  # (3,) [rad/s]


def position_of(m: Any) -> Position:
    pos = frames.ned_xyz_to_enu(m.x, m.y, m.z)
    vel = frames.ned_xyz_to_enu(m.vx, m.vy, m.vz)
    return Position(int(m.time_boot_ms), pos, vel)


def attitude_of(m: Any) -> Attitude | None:
    """ATTITUDE_QUATERNION or ATTITUDE; None if the message holds no attitude (NaN, zero q)."""
    if m.get_type() == "ATTITUDE_QUATERNION":
        q = (m.q1, m.q2, m.q3, m.q4)
        norm = math.sqrt(sum(c * c for c in q))
        if not norm > 0.5 or not math.isfinite(norm):
            return None
        roll, pitch, yaw = frames.euler_of_quat(q)
    else:
        roll, pitch, yaw = m.roll, m.pitch, m.yaw
    roll, pitch, yaw = frames.euler_ned_frd_to_enu_flu(roll, pitch, yaw)
    rates_frd = (m.rollspeed, m.pitchspeed, m.yawspeed)
    if not all(math.isfinite(c) for c in (roll, pitch, yaw, *rates_frd)):
        return None
    rates = frames.body_rates_frd_to_euler_rates_enu_flu(roll, pitch, rates_frd)
    return Attitude(int(m.time_boot_ms), np.array([roll, pitch, yaw]), rates)


@dataclass(frozen=True)
class Geodetic:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL


def global_of(m: Any) -> Geodetic:
    """GLOBAL_POSITION_INT's position."""
    return Geodetic(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)


def home_of(m: Any) -> Geodetic:
    """HOME_POSITION's position: where the vehicle's local origin is, on PX4 and ArduPilot."""
    return Geodetic(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)


@dataclass(frozen=True)
class ThrustProfile:
    """Newtons -> the normalized thrust the autopilot takes: linear through the hover
    throttle (DESIGN.md s6: with it a mass error moves only the leader's loop gain)."""

    hover_throttle: float  # the 0..1 value that holds the vehicle's weight
    weight_n: float  # the weight it holds there [N]

    def normalized(self, thrust_n: float) -> float:
        return min(1.0, max(0.0, thrust_n / self.weight_n * self.hover_throttle))

    @property
    def max_thrust_n(self) -> float:
        """The thrust at 1.0."""
        return self.weight_n / self.hover_throttle


def attitude_target(target_system: int, stamp_ms: int, euler_enu_flu: Array, thrust_norm: float) -> Any:
    """SET_ATTITUDE_TARGET for an ENU/FLU attitude; ``stamp_ms`` is the vehicle time of the
    telemetry it answers (a lockstep simulator waits for that echo; autopilots ignore it)."""
    q = frames.q_ned_frd_of_euler_enu_flu(*(float(c) for c in euler_enu_flu))
    return mav.MAVLink_set_attitude_target_message(
        int(stamp_ms) & 0xFFFFFFFF,
        target_system,
        1,
        ATTITUDE_AND_THRUST,
        [float(c) for c in q],
        0.0,
        0.0,
        0.0,
        float(thrust_norm),
    )


def signals(array_id: int, stamp_ms: int, values: Array) -> Any:
    """The controller's signals of one tick (SIGNAL_FIELDS order) as DEBUG_FLOAT_ARRAY."""
    data = [0.0] * 58
    for k, x in enumerate(values[: len(data)]):
        data[k] = float(x) if math.isfinite(float(x)) else math.nan
    return mav.MAVLink_debug_float_array_message(int(stamp_ms) * 1000, SIGNALS_NAME.encode(), array_id, data)


def split_float64(values: list[float]) -> list[float]:
    """Each value as two float32-representable numbers, hi + lo (exact to about 1e-14
    relative): DEBUG_FLOAT_ARRAY's data is float32."""
    out: list[float] = []
    for x in values:
        hi = float(np.float32(x))
        out += [hi, float(np.float32(x - hi))]
    return out


def join_float64(data: Array) -> Array:
    """``split_float64``'s inverse over the last axis: (..., 2k) -> (..., k)."""
    d = np.asarray(data, dtype=np.float64)
    return d[..., 0::2] + d[..., 1::2]


def world_record(array_id: int, t0_ms: float, values: list[float]) -> Any:
    """A vehicle's world placement (WORLD_FIELDS order) as DEBUG_FLOAT_ARRAY ``ql_world``."""
    data = split_float64(values) + [0.0] * (58 - 2 * len(values))
    return mav.MAVLink_debug_float_array_message(int(t0_ms) * 1000, WORLD_NAME.encode(), array_id, data)


def named_value(stamp_ms: int, name: str, value: float) -> Any:
    return mav.MAVLink_named_value_float_message(int(stamp_ms) & 0xFFFFFFFF, name.encode()[:10], float(value))


class LogEncoder:
    """Packs our own messages for the flight log only (never sent): the controller's signals,
    events and the vehicle table, from our system and component ids."""

    def __init__(self, system: int, component: int) -> None:
        self._mav = mav.MAVLink(None, srcSystem=system, srcComponent=component)

    def pack(self, msg: Any) -> bytes:
        return bytes(msg.pack(self._mav))

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> bytes:
        return self.pack(mav.MAVLink_statustext_message(severity, text.encode()[:50]))
