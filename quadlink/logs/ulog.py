"""Read a PX4 ULog (``.ulg``) into a ``FlightLog``: one vehicle, on its boot clock.

PX4's parser (pyulog) reads the file; this module picks the topics a flight review needs and
turns them into quadlink's frames with ``quadlink.model.frames`` only:

- ``vehicle_local_position`` x, y, z, vx, vy, vz (NED from the EKF origin; NaN where its
  ``*_valid`` flags say so), ``vehicle_global_position`` lat, lon, alt;
- ``vehicle_attitude`` q and ``vehicle_angular_velocity`` xyz (FRD). PX4's q (w, x, y, z)
  rotates FRD body vectors into NED, and PX4 sends it unchanged as ATTITUDE_QUATERNION
  (``ATTITUDE_QUATERNION.hpp``: ``msg.q1 = att.q[0]``...), so it is the very quaternion
  ``frames.eulers_enu_flu_of_q_ned_frd`` reads from MAVLink;
- ``vehicle_attitude_setpoint`` q_d and thrust_body (a multicopter's throttle is
  ``-thrust_body[2]``), as the setpoints it followed;
- ``vehicle_status`` nav_state (named as a HEARTBEAT's modes are: ``OFFBOARD``, ``AUTO.LOITER``) and
  arming_state (2 is armed, before and after 1.14 renamed STANDBY to DISARMED);
- the EKF origin (``vehicle_local_position`` ref_lat/ref_lon/ref_alt, else
  ``home_position``), the logged messages, the parameter MAV_SYS_ID.

Times: ``t_s`` is the topic's ``timestamp`` [us] in seconds; ``stamp_ms`` is ``timestamp //
1000``, what PX4 puts into the MAVLink ``time_boot_ms`` of the same sample.
"""

from __future__ import annotations

import contextlib
import io
import struct
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyulog import ULog

from quadlink.logs.flightlog import (
    Attitudes,
    FlightLog,
    Geodetics,
    Kinematic,
    Setpoints,
    Text,
    VehicleLog,
    one_vehicle,
)
from quadlink.model import frames

from ..errors import QuadlinkError

Array = NDArray[np.float64]
Columns = dict[str, NDArray[Any]]

MAGIC = b"ULog\x01\x12\x35"
HEADER_BYTES = 16  # magic, version, start timestamp
RATE_MATCH_S = 0.05  # an angular velocity this close to an attitude sample goes with it
ARMED = 2  # vehicle_status.ARMING_STATE_ARMED

# vehicle_status.nav_state, named as the tlog reader names them from a HEARTBEAT (as QGC shows them).
NAV_STATES = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO.MISSION",
    4: "AUTO.LOITER",
    5: "AUTO.RTL",
    6: "POSITION_SLOW",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STABILIZED",
    17: "AUTO.TAKEOFF",
    18: "AUTO.LAND",
    19: "AUTO.FOLLOW_TARGET",
    20: "AUTO.PRECLAND",
    21: "ORBIT",
    22: "AUTO.VTOL_TAKEOFF",
}


def read_ulog(path: str | Path) -> FlightLog:
    """The vehicle a ULog holds, in quadlink's frames (see the module's docstring).

    A file cut short is read up to its last whole message and says so in ``problems``; a file
    that is not a ULog at all raises a one-line ``QuadlinkError``."""
    name = str(path)
    data = _read_bytes(name)
    problems: list[str] = []
    whole = _whole_messages(data)
    if whole <= HEADER_BYTES or data[HEADER_BYTES + 2 : HEADER_BYTES + 3] not in _FIRST_TYPES:
        raise _fail(name, "no ULog message after the file header")
    # pyulog gets whole messages only: a short read makes it seek back to the start and loop
    ulog = _parse(name, data[:whole], problems)
    if whole < len(data):
        problems.append(
            f"{name}: cut off in a message at byte {whole} of {len(data)} (a truncated file): "
            f"read up to t = {ulog.last_timestamp / 1e6:.3f} s"
        )
    topics = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    sysid = int(ulog.initial_parameters.get("MAV_SYS_ID", 1))
    v = VehicleLog(sysid=sysid, source="ulog", autopilot="px4")
    v.kinematic = _kinematic(topics.get("vehicle_local_position"))
    v.attitude = _attitude(topics.get("vehicle_attitude"), topics.get("vehicle_angular_velocity"))
    v.target = _setpoints(topics.get("vehicle_attitude_setpoint"))
    v.global_position = _geodetics(topics.get("vehicle_global_position"))
    v.home = _origin(name, topics, problems)
    status = topics.get("vehicle_status")
    if status is not None:
        t = _seconds(status)
        v.modes = _changes(t, [NAV_STATES.get(int(s), str(int(s))) for s in status["nav_state"]])
        v.armed = _changes(t, [int(s) == ARMED for s in status["arming_state"]])
    v.texts = _texts(ulog)
    v.counts = {
        d.name if d.multi_id == 0 else f"{d.name}[{d.multi_id}]": len(d.data["timestamp"])
        for d in ulog.data_list
    }
    v.messages = sum(v.counts.values()) + len(v.texts)
    return one_vehicle(name, "ulog", v, problems, len(data))


# --- the file -----------------------------------------------------------------------------


def _fail(name: str, why: str) -> QuadlinkError:
    return QuadlinkError(f"{name}: not a PX4 ULog: {why}")


def _read_bytes(name: str) -> bytes:
    try:
        data = Path(name).read_bytes()
    except OSError as exc:
        raise _fail(name, f"cannot read it ({exc.strerror or exc})") from None
    if len(data) < HEADER_BYTES or not data.startswith(MAGIC):
        raise _fail(name, "it does not start with the ULog header") from None
    return data


def _parse(name: str, data: bytes, problems: list[str]) -> Any:
    """pyulog's ULog of the file's bytes. pyulog prints what it finds wrong instead of
    raising: its words become one problem line, not noise on the terminal."""
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            ulog = ULog(io.BytesIO(data))
    except Exception as exc:  # pyulog raises whatever its parsing hits on a broken file
        raise _fail(name, f"{type(exc).__name__}: {exc}") from None
    said = [line for line in printed.getvalue().splitlines() if line.strip()]
    if ulog.file_corruption or said:
        detail = f" ({said[0].strip()})" if said else ""
        problems.append(f"{name}: corrupt data skipped{detail}")
    return ulog


_FIRST_TYPES = {bytes([c]) for c in b"FIMPBQ"}  # a ULog's definitions section starts with one of these


def _whole_messages(data: bytes) -> int:
    """Where the last whole message ends: each is a uint16 payload size, a type byte and the
    payload, one after the other from the header on. A cut file ends inside one."""
    pos, end = HEADER_BYTES, len(data)
    size_of = struct.Struct("<H").unpack_from
    while pos + 3 <= end:
        (size,) = size_of(data, pos)
        if pos + 3 + size > end:
            break
        pos += 3 + size
    return pos


# --- the topics ---------------------------------------------------------------------------


def _seconds(c: Columns) -> Array:
    return np.asarray(c["timestamp"], dtype=np.float64) / 1e6


def _stamp_ms(c: Columns) -> Array:
    return (np.asarray(c["timestamp"], dtype=np.uint64) // 1000).astype(np.float64)


def _stack(c: Columns, *names: str) -> Array:
    return np.stack([np.asarray(c[n], dtype=np.float64) for n in names], axis=1)


def _valid(c: Columns, flag: str, values: Array) -> Array:
    """values with NaN in the rows whose validity flag is false (kept if the flag is absent)."""
    if flag in c:
        values[~np.asarray(c[flag], dtype=bool)] = np.nan
    return values


def _kinematic(c: Columns | None) -> Kinematic:
    if c is None:
        return Kinematic()
    pos = _stack(c, "x", "y", "z")
    vel = _stack(c, "vx", "vy", "vz")
    _valid(c, "xy_valid", pos[:, 0:2])
    _valid(c, "z_valid", pos[:, 2])
    _valid(c, "v_xy_valid", vel[:, 0:2])
    _valid(c, "v_z_valid", vel[:, 2])
    return Kinematic(
        t_s=_seconds(c),
        stamp_ms=_stamp_ms(c),
        pos_local_enu=frames.ned_to_enu(pos),
        vel_enu=frames.ned_to_enu(vel),
    )


def _attitude(att: Columns | None, rates: Columns | None) -> Attitudes:
    if att is None:
        return Attitudes()
    t = _seconds(att)
    euler = frames.eulers_enu_flu_of_q_ned_frd(_stack(att, "q[0]", "q[1]", "q[2]", "q[3]"))
    rates_flu = np.full((t.size, 3), np.nan)
    if rates is not None and len(rates["timestamp"]):
        frd = _stack(rates, "xyz[0]", "xyz[1]", "xyz[2]")
        rates_flu = frames.body_rates_frd_to_flu(_nearest(_seconds(rates), frd, t, RATE_MATCH_S))
    return Attitudes(t_s=t, stamp_ms=_stamp_ms(att), euler_enu_flu=euler, rates_flu=rates_flu)


def _nearest(t_from: Array, values: Array, t_at: Array, within_s: float) -> Array:
    """values (m, k) sampled at t_from (ascending), taken at t_at: the nearest sample within
    ``within_s``, NaN where there is none that close."""
    hi = np.clip(np.searchsorted(t_from, t_at), 0, t_from.size - 1)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(t_from[lo] - t_at) <= np.abs(t_from[hi] - t_at), lo, hi)
    out = values[pick].astype(np.float64)
    out[np.abs(t_from[pick] - t_at) > within_s] = np.nan
    return out


def _setpoints(c: Columns | None) -> Setpoints:
    if c is None:
        return Setpoints()
    if "q_d[0]" in c:
        euler = frames.eulers_enu_flu_of_q_ned_frd(_stack(c, "q_d[0]", "q_d[1]", "q_d[2]", "q_d[3]"))
    else:  # PX4 before quaternion setpoints
        euler = frames.eulers_ned_frd_to_enu_flu(_stack(c, "roll_body", "pitch_body", "yaw_body"))
    t = _seconds(c)
    thrust = (
        -np.asarray(c["thrust_body[2]"], dtype=np.float64)
        if "thrust_body[2]" in c
        else np.full(t.size, np.nan)
    )
    return Setpoints(t_s=t, stamp_ms=_stamp_ms(c), euler_enu_flu=euler, thrust=thrust)


def _geodetics(c: Columns | None) -> Geodetics:
    if c is None:
        return Geodetics()
    lat, lon, alt = (np.asarray(c[k], dtype=np.float64) for k in ("lat", "lon", "alt"))
    return Geodetics(t_s=_seconds(c), lat_deg=lat, lon_deg=lon, alt_m=alt)


def _origin(name: str, topics: dict[str, Columns], problems: list[str]) -> tuple[float, float, float] | None:
    """The local origin: the EKF's reference point while it has one (the position's own
    origin), else the home position."""
    lp = topics.get("vehicle_local_position")
    rows: Array = np.zeros((0, 3))
    if lp is not None and {"ref_lat", "xy_global", "z_global"} <= lp.keys():
        ok = np.asarray(lp["xy_global"], bool) & np.asarray(lp["z_global"], bool)
        rows = _stack(lp, "ref_lat", "ref_lon", "ref_alt")[ok]
    home = topics.get("home_position")
    if rows.size == 0 and home is not None:
        ok = np.asarray(home.get("valid_hpos", np.ones(len(home["timestamp"]), bool)), bool)
        rows = _stack(home, "lat", "lon", "alt")[ok]
    if rows.size == 0:
        return None
    moved = np.abs(rows - rows[0]) > np.array([1e-7, 1e-7, 0.01])
    if moved.any():
        problems.append(f"{name}: the local origin moves during the log: positions use its first place")
    lat, lon, alt = (float(c) for c in rows[0])
    return lat, lon, alt


def _changes(t: Array, values: list[Any]) -> list[tuple[float, Any]]:
    """(t, value) where the value differs from the one before (the first one included)."""
    out: list[tuple[float, Any]] = []
    for ti, value in zip(t, values, strict=True):
        if not out or out[-1][1] != value:
            out.append((float(ti), value))
    return out


def _severity(level: int) -> int:
    """PX4 writes the ASCII digit of the Linux log level, the same numbers as MAV_SEVERITY."""
    if ord("0") <= level <= ord("7"):
        return level - ord("0")
    return min(max(level, 0), 7)


def _texts(ulog: Any) -> list[Text]:
    found = list(ulog.logged_messages)
    for tagged in ulog.logged_messages_tagged.values():
        found.extend(tagged)
    texts = [Text(m.timestamp / 1e6, _severity(int(m.log_level)), str(m.message)) for m in found]
    return sorted(texts, key=lambda x: x.t_s)


__all__ = ["NAV_STATES", "read_ulog"]
