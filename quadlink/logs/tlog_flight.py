"""A ``.tlog`` as a ``FlightLog``: every vehicle's telemetry, setpoints, modes and texts in
quadlink's frames, and quadlink's own log-only records where the log is one of ours.

Vehicles are told apart by system id: a system that sends an autopilot's HEARTBEAT, or
telemetry, is a vehicle; a ground station (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) is not.
Setpoints belong to the vehicle they target, whoever sent them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from quadlink.logs.flightlog import (
    Attitudes,
    FlightLog,
    Geodetics,
    Kinematic,
    QuadlinkRecords,
    Setpoints,
    Signals,
    Text,
    VehicleLog,
    WorldRecord,
)
from quadlink.mavlink import modes
from quadlink.mavlink.codec import SIGNALS_NAME, WORLD_FIELDS, WORLD_NAME, join_float64
from quadlink.mavlink.link import SOURCE_COMPONENT, SOURCE_SYSTEM
from quadlink.model import frames

from .tlog import Columns, Tlog, read_tlog

Array = NDArray[np.float64]

MESSAGES = (
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "ATTITUDE_QUATERNION",
    "ATTITUDE",
    "SET_ATTITUDE_TARGET",
    "ATTITUDE_TARGET",
    "GLOBAL_POSITION_INT",
    "HOME_POSITION",
    "STATUSTEXT",
    "DEBUG_FLOAT_ARRAY",
)
_GCS_TYPE = 6  # MAV_TYPE_GCS
_NO_AUTOPILOT = 8  # MAV_AUTOPILOT_INVALID
_AUTOPILOTS = {12: modes.PX4, 3: modes.ARDUPILOT}  # MAV_AUTOPILOT_PX4, _ARDUPILOTMEGA
_TELEMETRY = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE", "GLOBAL_POSITION_INT")


def read_flight_tlog(path: str | Path) -> FlightLog:
    """Read a ``.tlog`` (ours, a ground station's, pymavlink's) into a FlightLog."""
    log = read_tlog(path, MESSAGES)
    _unwind_clock(log)
    vehicles = {sysid: _vehicle(log, sysid) for sysid in _vehicle_ids(log)}
    s = log.stats
    stats: dict[str, float | int] = {
        "bytes": s.bytes,
        "messages": s.records,
        "seconds": 0.0 if s.first_us is None or s.last_us is None else (s.last_us - s.first_us) * 1e-6,
    }
    return FlightLog([str(path)], "tlog", vehicles, _quadlink(log), s.problems(), stats)


JUMP_BACK_US = 1000  # a record stamped this much before the one before it: the clock jumped


def _unwind_clock(log: Tlog) -> None:
    """Records are in the order things happened: a clock that jumps back (NTP, a ground
    station's clock set) would fold the log's time onto itself. After a jump every record is
    moved forward by it; a lone record stamped early (the next is on time again) takes the
    time of the one before. In place, on every column."""
    t = log.t_us.astype(np.int64)
    fixed = t.copy()
    jumps = np.nonzero(np.diff(t) < -JUMP_BACK_US)[0] + 1
    for k in jumps[:10_000]:
        if fixed[k] >= fixed[k - 1] - JUMP_BACK_US:
            continue  # already repaired by an earlier jump's shift
        lone = k + 1 < t.size and fixed[k + 1] >= fixed[k - 1] - JUMP_BACK_US
        if lone:
            fixed[k] = fixed[k - 1]
        else:
            fixed[k:] += fixed[k - 1] - fixed[k]
    if jumps.size == 0:
        return
    for c in log.columns.values():
        c.t_us = fixed[c.index]


def _vehicle_ids(log: Tlog) -> list[int]:
    ids: set[int] = set()
    hb = log.columns.get("HEARTBEAT")
    if hb is not None:
        real = (hb.fields["type"] != _GCS_TYPE) & (hb.fields["autopilot"] != _NO_AUTOPILOT)
        ids.update(int(x) for x in np.unique(hb.sysid[real]))
    for name in _TELEMETRY:
        c = log.columns.get(name)
        if c is not None:
            ids.update(int(x) for x in np.unique(c.sysid))
    if not _sends_telemetry(log, SOURCE_SYSTEM):
        ids.discard(SOURCE_SYSTEM)
    return sorted(ids)


_AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1


def _sends_telemetry(log: Tlog, sysid: int) -> bool:
    return any((c := log.columns.get(n)) is not None and bool(np.any(c.sysid == sysid)) for n in _TELEMETRY)


def _rows(log: Tlog, name: str, sysid: int, compids: Iterable[int] | None = None) -> Columns | None:
    """The messages of one type from one system (from its autopilot components if given)."""
    c = log.columns.get(name)
    if c is None:
        return None
    keep = c.sysid == sysid
    if compids is not None:
        keep &= np.isin(c.compid, list(compids))
    return _take(c, keep) if np.any(keep) else None


def _take(c: Columns, keep: NDArray[np.bool_]) -> Columns:
    return Columns(
        c.name,
        c.t_us[keep],
        c.sysid[keep],
        c.compid[keep],
        c.index[keep],
        {k: v[keep] for k, v in c.fields.items()},
    )


def _seconds(t_us: NDArray[np.int64]) -> Array:
    return t_us.astype(np.float64) * 1e-6


def _f64(c: Columns, *names: str) -> Array:
    return np.stack([c.fields[n].astype(np.float64) for n in names], axis=-1)


def _vehicle(log: Tlog, sysid: int) -> VehicleLog:
    hb = _rows(log, "HEARTBEAT", sysid)
    autopilot, comps = None, None
    if hb is not None:
        ap = hb.fields["autopilot"] != _NO_AUTOPILOT
        if np.any(ap):
            hb = _take(hb, ap)
            comps = sorted({int(x) for x in hb.compid})
            if _AUTOPILOT_COMPONENT in comps:
                # as the session listens: the autopilot's component only (a camera's, or a
                # forger's, telemetry on the system id is not the vehicle's)
                comps = [_AUTOPILOT_COMPONENT]
            autopilot = _AUTOPILOTS.get(int(hb.fields["autopilot"][0]))
    v = VehicleLog(sysid, "tlog", autopilot)
    v.kinematic = _kinematic(_rows(log, "LOCAL_POSITION_NED", sysid, comps))
    v.attitude = _attitude(
        _rows(log, "ATTITUDE_QUATERNION", sysid, comps), _rows(log, "ATTITUDE", sysid, comps)
    )
    v.sent = _setpoints(_targeting(log, sysid))
    v.target = _setpoints(_rows(log, "ATTITUDE_TARGET", sysid, comps))
    v.global_position = _global(_rows(log, "GLOBAL_POSITION_INT", sysid, comps))
    home = _rows(log, "HOME_POSITION", sysid, comps)
    if hb is not None:
        v.heartbeat_t_s = _seconds(hb.t_us)
        v.modes, v.armed = _modes(hb, autopilot)
    if home is not None:
        # the one before the first arming, as ``quadlink fly`` reads it (PX4 moves home at arming)
        armed_at = next((t for t, on in v.armed if on), np.inf)
        k = max(int(np.searchsorted(_seconds(home.t_us), armed_at)) - 1, 0)
        v.home = (
            float(home.fields["latitude"][k]) * 1e-7,
            float(home.fields["longitude"][k]) * 1e-7,
            float(home.fields["altitude"][k]) * 1e-3,
        )
    v.texts = _texts(_rows(log, "STATUSTEXT", sysid))
    v.counts = {name: n for (s, _c, name), n in log.counts.items() if s == sysid}
    v.messages = sum(v.counts.values())
    return v


def _targeting(log: Tlog, sysid: int) -> Columns | None:
    c = log.columns.get("SET_ATTITUDE_TARGET")
    if c is None:
        return None
    keep = c.fields["target_system"] == sysid
    return _take(c, keep) if np.any(keep) else None


def _kinematic(c: Columns | None) -> Kinematic:
    if c is None:
        return Kinematic()
    return Kinematic(
        _seconds(c.t_us),
        c.index,
        c.fields["time_boot_ms"].astype(np.float64),
        frames.ned_to_enu(_f64(c, "x", "y", "z")),
        frames.ned_to_enu(_f64(c, "vx", "vy", "vz")),
    )


def _attitude(quat: Columns | None, euler: Columns | None) -> Attitudes:
    """From ATTITUDE_QUATERNION where the log has it (ATTITUDE repeats it), else ATTITUDE;
    samples that hold no attitude (NaN, a zero quaternion) are dropped, as the flight does."""
    if quat is not None:
        c = quat
        e = frames.eulers_enu_flu_of_q_ned_frd(_f64(c, "q1", "q2", "q3", "q4"))
    elif euler is not None:
        c = euler
        e = frames.eulers_ned_frd_to_enu_flu(_f64(c, "roll", "pitch", "yaw"))
    else:
        return Attitudes()
    rates = frames.body_rates_frd_to_flu(_f64(c, "rollspeed", "pitchspeed", "yawspeed"))
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(rates), axis=1)
    return Attitudes(
        _seconds(c.t_us[ok]), c.index[ok], c.fields["time_boot_ms"][ok].astype(np.float64), e[ok], rates[ok]
    )


ATTITUDE_IGNORE = 128  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE: a rates-only setpoint


def _setpoints(c: Columns | None) -> Setpoints:
    """Attitude setpoints; rates-only ones (their quaternion ignored) hold no attitude."""
    if c is not None and "type_mask" in c.fields:
        has = (c.fields["type_mask"].astype(np.int64) & ATTITUDE_IGNORE) == 0
        c = _take(c, has) if np.any(has) else None
    if c is None:
        return Setpoints()
    q = c.fields["q"].astype(np.float64)
    return Setpoints(
        _seconds(c.t_us),
        c.index,
        c.fields["time_boot_ms"].astype(np.float64),
        frames.eulers_enu_flu_of_q_ned_frd(q),
        c.fields["thrust"].astype(np.float64),
    )


def _global(c: Columns | None) -> Geodetics:
    if c is None:
        return Geodetics()
    fix = (c.fields["lat"] != 0) | (c.fields["lon"] != 0)
    return Geodetics(
        _seconds(c.t_us[fix]),
        c.fields["lat"][fix] * 1e-7,
        c.fields["lon"][fix] * 1e-7,
        c.fields["alt"][fix] * 1e-3,
    )


def _modes(hb: Columns, autopilot: str | None) -> tuple[list[tuple[float, str]], list[tuple[float, bool]]]:
    out_modes: list[tuple[float, str]] = []
    out_armed: list[tuple[float, bool]] = []
    for t_us, base, custom in zip(hb.t_us, hb.fields["base_mode"], hb.fields["custom_mode"], strict=True):
        t = float(t_us) * 1e-6
        name = modes.mode_name(autopilot, int(base), int(custom))
        if not out_modes or out_modes[-1][1] != name:
            out_modes.append((t, name))
        armed = bool(int(base) & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
        if not out_armed or out_armed[-1][1] != armed:
            out_armed.append((t, armed))
    return out_modes, out_armed


def _texts(c: Columns | None) -> list[Text]:
    if c is None:
        return []
    return [
        Text(float(t) * 1e-6, int(sev), _str(txt))
        for t, sev, txt in zip(c.t_us, c.fields["severity"], c.fields["text"], strict=True)
    ]


def _str(b: bytes | np.bytes_) -> str:
    return bytes(b).split(b"\0", 1)[0].decode("utf-8", errors="replace")


# ---------------------------------------------------------------------- quadlink's own records
def _quadlink(log: Tlog) -> QuadlinkRecords | None:
    """The vehicle table, events, signals and world placements quadlink logs from its own ids."""
    ours = _rows(log, "STATUSTEXT", SOURCE_SYSTEM, [SOURCE_COMPONENT])
    arrays = _rows(log, "DEBUG_FLOAT_ARRAY", SOURCE_SYSTEM, [SOURCE_COMPONENT])
    if ours is None and arrays is None:
        return None
    q = QuadlinkRecords()
    if ours is not None:
        for t_us, seq, raw in zip(ours.t_us, ours.index, ours.fields["text"], strict=True):
            _take_text(q, float(t_us) * 1e-6, int(seq), _str(raw))
    if not q.table:
        return None  # someone else's ground station on 255/191, not a quadlink flight
    if arrays is not None:
        names = np.array([_str(n) for n in arrays.fields["name"]])
        _take_signals(q, _take(arrays, names == SIGNALS_NAME))
        _take_world(q, _take(arrays, names == WORLD_NAME))
    for sysid in {row[3] for row in q.table}:
        for text in _texts(_rows(log, "STATUSTEXT", sysid)):
            if text.text.startswith("scenario t0 ") and text.text.endswith(" ms"):
                q.scenario_t0_ms[sysid] = float(text.text.split()[2])
    return q


def _take_text(q: QuadlinkRecords, t: float, seq: int, text: str) -> None:
    words = text.split()
    if len(words) == 7 and words[:2] == ["ql", "vehicle"] and words[5] == "sysid":
        q.table.append((int(words[2]), words[3], words[4], int(words[6])))
    elif text.startswith("ql ") and ": " in text:
        name, what = text[3:].split(": ", 1)
        q.events.append((t, name, what, seq))


def _take_signals(q: QuadlinkRecords, c: Columns) -> None:
    ids = c.fields["array_id"]
    for i in np.unique(ids):
        rows = ids == i
        q.signals[int(i)] = Signals(
            _seconds(c.t_us[rows]),
            c.index[rows],
            c.fields["time_usec"][rows].astype(np.float64) * 1e-3,
            c.fields["data"][rows].astype(np.float64),
        )


def _take_world(q: QuadlinkRecords, c: Columns) -> None:
    for i, data in zip(c.fields["array_id"], c.fields["data"], strict=True):
        v = join_float64(data[: 2 * len(WORLD_FIELDS)])
        f = {name: float(x) for name, x in zip(WORLD_FIELDS, v, strict=True)}
        heading = None
        if math.isfinite(f["yaw_start_rad"]) and f["yaw_rate_rad_s"] > 0.0:
            heading = (f["yaw_start_rad"], f["yaw_end_rad"], f["yaw_rate_rad_s"])
        q.world[int(i)] = WorldRecord(
            v[0:3].copy(),
            float(v[3]),
            float(v[4]),
            float(v[5]),
            float(v[6]),
            join_enu_m=v[7:10].copy(),
            join_s=float(v[10]),
            join_rate_enu_m_s=v[14:17].copy(),
            heading=heading,
            frame_yaw_rad=f["frame_yaw_rad"] if f["frame_given"] == 1.0 else None,
        )
