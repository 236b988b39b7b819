"""What a flight log says about each vehicle, whatever the log's format (``.tlog``, PX4 ULog,
ArduPilot dataflash): the one shape every reader fills and ``quadlink replay`` works from.

Frames and units are quadlink's (DESIGN.md s4): ENU/FLU, SI, radians. Positions are still
relative to the vehicle's own local origin; ``replay`` puts them into one world frame.

Times: ``t_s`` is the log's own clock in seconds (a ``.tlog``: the wall-clock stamp of each
record; ULog and dataflash: the vehicle's boot clock), the same clock for every vehicle of one
log. ``stamp_ms`` is the vehicle's boot-clock stamp carried by the message itself
(``time_boot_ms``), the clock quadlink's flight loop runs on; NaN where a format has none.
``seq`` is each sample's place in the file (a ``.tlog``'s record order: the order things
happened in for the flight loop); empty where a reader does not know it.
Every array of a series has the series' length m along its first axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def _empty(*shape: int) -> Array:
    return np.zeros((0, *shape), dtype=np.float64)


def _no_seq() -> NDArray[np.int64]:
    return np.zeros(0, dtype=np.int64)


@dataclass
class Kinematic:
    """Position and velocity reports (LOCAL_POSITION_NED, vehicle_local_position, XKF1)."""

    t_s: Array = field(default_factory=_empty)  # (m,)
    seq: NDArray[np.int64] = field(default_factory=_no_seq)
    stamp_ms: Array = field(default_factory=_empty)  # (m,)
    pos_local_enu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) [m] from its origin
    vel_enu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) [m/s]


@dataclass
class Attitudes:
    """Attitude reports (ATTITUDE_QUATERNION / ATTITUDE, vehicle_attitude, ATT)."""

    t_s: Array = field(default_factory=_empty)
    seq: NDArray[np.int64] = field(default_factory=_no_seq)
    stamp_ms: Array = field(default_factory=_empty)
    euler_enu_flu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) roll, pitch, yaw [rad]
    rates_flu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) body rates [rad/s]; NaN if absent


@dataclass
class Setpoints:
    """Attitude + thrust setpoints: the ones sent to the vehicle (SET_ATTITUDE_TARGET), or the
    ones it reports following (ATTITUDE_TARGET, vehicle_attitude_setpoint, ATT.Des*)."""

    t_s: Array = field(default_factory=_empty)
    seq: NDArray[np.int64] = field(default_factory=_no_seq)
    stamp_ms: Array = field(default_factory=_empty)  # SET_ATTITUDE_TARGET: the stamp it echoes
    euler_enu_flu: Array = field(default_factory=lambda: _empty(3))  # (m, 3) [rad]
    thrust: Array = field(default_factory=_empty)  # (m,) normalized 0..1; NaN if absent


@dataclass
class Geodetics:
    """Global positions (GLOBAL_POSITION_INT, vehicle_global_position, POS)."""

    t_s: Array = field(default_factory=_empty)
    lat_deg: Array = field(default_factory=_empty)
    lon_deg: Array = field(default_factory=_empty)
    alt_m: Array = field(default_factory=_empty)  # AMSL


@dataclass
class Text:
    t_s: float
    severity: int  # MAV_SEVERITY (0 emergency .. 7 debug)
    text: str


@dataclass
class VehicleLog:
    """One vehicle (a MAVLink system id; a ULog or dataflash file is one vehicle)."""

    sysid: int
    source: str  # "tlog", "ulog" or "dataflash"
    autopilot: str | None = None  # "px4", "ardupilot", or None if the log does not say
    kinematic: Kinematic = field(default_factory=Kinematic)
    attitude: Attitudes = field(default_factory=Attitudes)
    sent: Setpoints = field(default_factory=Setpoints)  # setpoints sent to it
    target: Setpoints = field(default_factory=Setpoints)  # setpoints it reported following
    global_position: Geodetics = field(default_factory=Geodetics)
    home: tuple[float, float, float] | None = None  # (lat_deg, lon_deg, alt_m AMSL) of its local origin
    modes: list[tuple[float, str]] = field(default_factory=list)  # (t_s, mode) at each change
    armed: list[tuple[float, bool]] = field(default_factory=list)  # (t_s, armed) at each change
    heartbeat_t_s: Array = field(default_factory=_empty)  # (k,) every heartbeat (link gaps)
    texts: list[Text] = field(default_factory=list)
    messages: int = 0  # messages it sent that the log holds
    counts: dict[str, int] = field(default_factory=dict)  # by message name

    def span_s(self) -> tuple[float, float] | None:
        """First and last time anything of it was logged."""
        ts = [a for a in (self.kinematic.t_s, self.attitude.t_s, self.heartbeat_t_s) if a.size]
        if not ts:
            return None
        return float(min(a[0] for a in ts)), float(max(a[-1] for a in ts))


@dataclass
class Signals:
    """quadlink's own per-tick controller signals (DEBUG_FLOAT_ARRAY ``ql_ctl``), one vehicle."""

    t_s: Array = field(default_factory=_empty)  # (m,) log time of the record
    seq: NDArray[np.int64] = field(default_factory=_no_seq)
    stamp_ms: Array = field(default_factory=_empty)  # (m,) the telemetry stamp of the tick
    values: Array = field(default_factory=lambda: _empty(0))  # (m, k) in codec.SIGNAL_FIELDS order


@dataclass
class WorldRecord:
    """Where quadlink put one vehicle (logged once, at mission start)."""

    origin_enu: Array  # (3,) [m] world position of its local origin
    clock_offset_ms: float  # its clock minus the leader's
    t0_ms: float  # mission start on the fleet (leader's) clock
    hover_throttle: float  # its thrust profile: the normalized thrust that holds ...
    weight_n: float  # ... this weight [N]
    join_enu_m: Array = field(default_factory=lambda: np.zeros(3))  # its start error, taken away ...
    join_s: float = 0.0  # ... over this long (quadlink.model.mission.Join), with its rate
    join_rate_enu_m_s: Array = field(default_factory=lambda: np.zeros(3))
    heading: tuple[float, float, float] | None = None  # the leader's (start, end or NaN, rate) [rad]
    frame_yaw_rad: float | None = None  # the slots' frame; None: the leader's measured yaw (older logs)


@dataclass
class QuadlinkRecords:
    """What only a ``quadlink fly`` log holds (messages from quadlink's own ids, log-only)."""

    table: list[tuple[int, str, str, int]] = field(default_factory=list)  # (index, name, role, sysid)
    events: list[tuple[float, str, str, int]] = field(default_factory=list)  # (t_s, vehicle, what, seq)
    signals: dict[int, Signals] = field(default_factory=dict)  # by vehicle index
    world: dict[int, WorldRecord] = field(default_factory=dict)  # by vehicle index
    scenario_t0_ms: dict[int, float] = field(
        default_factory=dict
    )  # by sysid: sitl_mock's scenario clock start


@dataclass
class FlightLog:
    paths: list[str]
    format: str  # "tlog", "ulog", "dataflash"
    vehicles: dict[int, VehicleLog]  # by sysid
    quadlink: QuadlinkRecords | None = None  # None: not a quadlink log
    problems: list[str] = field(default_factory=list)  # bad data found and skipped, one line each
    stats: dict[str, float | int] = field(default_factory=dict)  # bytes, messages, seconds, ...


def one_vehicle(path: str, fmt: str, v: VehicleLog, problems: list[str], size: int) -> FlightLog:
    """The FlightLog of an onboard log (ULog, dataflash): one vehicle, its own file."""
    span = v.span_s()
    stats: dict[str, float | int] = {"bytes": size, "messages": v.messages}
    if span is not None:
        stats["seconds"] = span[1] - span[0]
    return FlightLog(paths=[path], format=fmt, vehicles={v.sysid: v}, problems=problems, stats=stats)
