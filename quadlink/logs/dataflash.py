"""Read an ArduPilot dataflash log (``.bin``) into a ``FlightLog``: one vehicle, on its boot clock.

pymavlink's DFReader indexes the file and reads its FMT layouts; the Copter 4.x messages a
flight review needs are decoded from that index with numpy, a whole type at once, and turned
into quadlink's frames with ``quadlink.model.frames`` only:

- ``XKF1`` of the primary core (C = 0): PN, PE, PD, VN, VE, VD, NED from the EKF origin; else
  ``NKF1`` (EKF2); else ``POS`` placed around the origin, with no velocity;
- ``ATT`` Roll, Pitch, Yaw (degrees, yaw 0..360) and DesRoll, DesPitch, DesYaw, the attitude
  it followed; ``CTUN`` ThO, the throttle it put out, as that setpoint's thrust;
- ``RATE`` R, P, Y (deg/s, FRD), else ``IMU`` GyrX..Z of the first IMU (rad/s), for the rates;
- ``POS`` Lat, Lng, Alt; ``ORGN`` the EKF origin (Type 0, else home: Type 1);
- ``MODE`` ModeNum (Copter's names), ``ARM`` ArmState and ``EV`` 10 / 11 (armed / disarmed),
  ``MSG`` (no severity in the log: INFO), the parameter SYSID_THISMAV.

Times: ``t_s`` is ``TimeUS`` in seconds; ``stamp_ms`` is ``TimeUS // 1000``, the millisecond
clock of ArduPilot's MAVLink ``time_boot_ms``.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink import DFReader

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
from quadlink.mavlink import modes
from quadlink.model import frames

from ..errors import QuadlinkError

Array = NDArray[np.float64]

HEAD = b"\xa3\x95\x80"  # a dataflash log opens with the FMT record that defines FMT
RATE_MATCH_S = 0.05  # a rate or throttle sample this close to an attitude sample goes with it
EV_ARMED, EV_DISARMED = 10, 11
MSG_SEVERITY = 6  # MAV_SEVERITY_INFO: MSG records carry none

# The columns read of each message type (a column a log lacks reads as NaN).
COLUMNS: dict[str, tuple[str, ...]] = {
    "XKF1": ("TimeUS", "C", "PN", "PE", "PD", "VN", "VE", "VD"),
    "NKF1": ("TimeUS", "C", "PN", "PE", "PD", "VN", "VE", "VD"),
    "ATT": ("TimeUS", "Roll", "Pitch", "Yaw", "DesRoll", "DesPitch", "DesYaw"),
    "RATE": ("TimeUS", "R", "P", "Y"),
    "IMU": ("TimeUS", "I", "GyrX", "GyrY", "GyrZ"),
    "CTUN": ("TimeUS", "ThO"),
    "POS": ("TimeUS", "Lat", "Lng", "Alt"),
    "ORGN": ("TimeUS", "Type", "Lat", "Lng", "Alt"),
    "MODE": ("TimeUS", "Mode", "ModeNum"),
    "ARM": ("TimeUS", "ArmState"),
    "EV": ("TimeUS", "Id"),
}


def read_dataflash(path: str | Path) -> FlightLog:
    """The vehicle a dataflash log holds, in quadlink's frames (see the module's docstring).

    A file cut short is read up to its last whole record and says so in ``problems``; a file
    that is not a dataflash log at all raises a one-line ``QuadlinkError``."""
    name = str(path)
    size = _check(name)
    problems: list[str] = []
    tables, texts, params, (start, length) = _read(name, problems)
    if start + length > size:
        last = max((t[-1, 0] for t in tables.values() if t.size), default=0.0) / 1e6
        problems.append(
            f"{name}: cut off in a record at byte {start} of {size} (a truncated file): "
            f"read up to t = {last:.3f} s"
        )
    sysid = int(params.get("SYSID_THISMAV", 1))
    v = VehicleLog(sysid=sysid, source="dataflash", autopilot="ardupilot")
    v.home = _origin(tables["ORGN"])
    v.kinematic = _kinematic(name, tables, v.home, problems)
    v.attitude, v.target = _attitude(tables)
    pos = tables["POS"]
    v.global_position = Geodetics(t_s=_t(pos), lat_deg=pos[:, 1], lon_deg=pos[:, 2], alt_m=pos[:, 3])
    v.modes = _modes(tables["MODE"])
    v.armed = _armed(tables["ARM"], tables["EV"])
    v.texts = texts
    v.counts = {k: int(t.shape[0]) for k, t in tables.items() if t.size}
    v.messages = sum(v.counts.values()) + len(texts)
    return one_vehicle(name, "dataflash", v, problems, size)


# --- the file -----------------------------------------------------------------------------


def _fail(name: str, why: str) -> QuadlinkError:
    return QuadlinkError(f"{name}: not an ArduPilot dataflash log: {why}")


def _check(name: str) -> int:
    """The file's size, once its first bytes say it is a dataflash log (DFReader itself reads
    anything, reporting each byte it skips on the terminal)."""
    try:
        with open(name, "rb") as f:
            head = f.read(len(HEAD))
            size = f.seek(0, 2)
    except OSError as exc:
        raise _fail(name, f"cannot read it ({exc.strerror or exc})") from None
    if head != HEAD:
        raise _fail(name, "it does not start with a FMT record")
    return size


def _read(
    name: str, problems: list[str]
) -> tuple[dict[str, Array], list[Text], dict[str, float], tuple[int, int]]:
    """Every wanted record as one table per type (rows in file order: COLUMNS' columns, then
    the record's byte offset), the texts, the parameters, and where the last record starts and
    how long it is.

    DFReader indexes the file (its compiled indexer: where each record of each type starts)
    and knows each type's layout from the FMT records; the records of a type are then decoded
    all at once through a numpy view of that layout, where DFReader's record-by-record
    decoding would take a minute for an hour's log."""
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            reader = DFReader.DFReader_binary(name, zero_time_base=True)
    except Exception as exc:  # DFReader raises whatever its parsing hits on a broken file
        raise _fail(name, f"{type(exc).__name__}: {exc}") from None
    said = [line for line in printed.getvalue().splitlines() if line.strip()]
    if said:
        more = f" (and {len(said) - 1} more)" if len(said) > 1 else ""
        problems.append(f"{name}: bad data skipped: {said[0].strip()}{more}")
    data = np.frombuffer(reader.data_map, dtype=np.uint8)  # no copy: the reader's map of the file
    tables = {kind: _columns(_records(reader, data, kind), columns) for kind, columns in COLUMNS.items()}
    texts = _texts(_records(reader, data, "MSG"))
    params = _params(_records(reader, data, "PARM"))
    last = _last_record(reader)
    del data  # the map cannot close while a view of it is alive; the tables are copies
    reader.close()
    return tables, texts, params, last


def _texts(msg: _Records | None) -> list[Text]:
    if msg is None or not {"TimeUS", "Message"} <= msg.fmt.colhash.keys():
        return []
    pairs = zip(msg.rows["TimeUS"], msg.rows["Message"], strict=True)
    return [Text(float(t) / 1e6, MSG_SEVERITY, _text(m)) for t, m in pairs]


def _params(parm: _Records | None) -> dict[str, float]:
    if parm is None or not {"Name", "Value"} <= parm.fmt.colhash.keys():
        return {}
    return {_text(n): float(v) for n, v in zip(parm.rows["Name"], parm.rows["Value"], strict=True)}


# DFReader's struct codes (FORMAT_TO_STRUCT) as numpy types.
_NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "q": "<i8", "Q": "<u8"}
_NUMPY.update({"f": "<f4", "d": "<f8", "e": "<f2", "s": "S"})


@dataclass(frozen=True)
class _Records:
    """All whole records of one type: a numpy structured array in the type's layout, and
    where each starts in the file."""

    rows: NDArray[Any]
    offsets: NDArray[np.int64]
    fmt: Any  # DFReader's DFFormat: columns, multipliers


def _records(reader: Any, data: NDArray[np.uint8], kind: str) -> _Records | None:
    """The records of one type; None if the log has none or a layout this cannot decode."""
    type_id = reader.name_to_id.get(kind)
    fmt = reader.formats.get(type_id)
    if fmt is None or not reader.offsets[type_id]:
        return None
    try:
        codes = re.findall(r"(\d*)([a-zA-Z])", fmt.msg_struct.lstrip("<"))
        fields = [
            (c, _NUMPY[t] + (n if t == "s" else "")) for c, (n, t) in zip(fmt.columns, codes, strict=True)
        ]
        dtype = np.dtype(fields)
    except (KeyError, ValueError, TypeError):  # a FMT record this reader cannot lay out
        return None
    offsets = np.asarray(reader.offsets[type_id], dtype=np.int64)
    offsets = offsets[offsets + 3 + dtype.itemsize <= data.size]  # a record cut off at the end
    body = data[offsets[:, None] + 3 + np.arange(dtype.itemsize)]  # (m, record bytes), a copy
    return _Records(body.view(dtype).reshape(-1), offsets, fmt)


def _columns(records: _Records | None, columns: tuple[str, ...]) -> Array:
    """(m, len(columns) + 1) floats: the columns in the units DFReader gives them (its
    multipliers: centidegrees -> degrees, 1e-7 degrees -> degrees), NaN for a column the log
    lacks, then the byte offset."""
    if records is None:
        return np.zeros((0, len(columns) + 1))
    fmt = records.fmt
    out = np.full((records.offsets.size, len(columns) + 1), np.nan)
    for k, column in enumerate(columns):
        if column in fmt.colhash:
            out[:, k] = records.rows[column].astype(np.float64)
            mult = fmt.msg_mults[fmt.colhash[column]]
            if mult is not None:
                out[:, k] *= mult
    out[:, -1] = records.offsets
    return out


def _text(raw: bytes) -> str:
    return bytes(raw).split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _last_record(reader: Any) -> tuple[int, int]:
    """(offset, length) of the record that starts last in the file, from DFReader's index."""
    offset, kind = max(((offs[-1], k) for k, offs in enumerate(reader.offsets) if offs), default=(0, -1))
    fmt = reader.formats.get(kind)
    return offset, fmt.len if fmt is not None else 0


# --- the records --------------------------------------------------------------------------


def _t(table: Array) -> Array:
    return table[:, 0] / 1e6


def _ms(table: Array) -> Array:
    return np.floor(table[:, 0] / 1000.0)


def _seq(table: Array) -> NDArray[np.int64]:
    return table[:, -1].astype(np.int64)


def _first(instance: Array) -> NDArray[np.bool_]:
    """The rows of the first instance (EKF core C, IMU I): 0, or no instance column at all."""
    return (instance == 0.0) | np.isnan(instance)


def _origin(orgn: Array) -> tuple[float, float, float] | None:
    for origin_type in (0.0, 1.0):  # the EKF origin, else home
        rows = orgn[orgn[:, 1] == origin_type]
        if rows.size:
            lat, lon, alt = (float(c) for c in rows[0, 2:5])
            return lat, lon, alt
    return None


def _kinematic(
    name: str, tables: dict[str, Array], origin: tuple[float, float, float] | None, problems: list[str]
) -> Kinematic:
    for kind in ("XKF1", "NKF1"):
        ekf = tables[kind]
        ekf = ekf[_first(ekf[:, 1])]  # the primary core
        if ekf.size:
            pos, vel = frames.ned_to_enu(ekf[:, 2:5]), frames.ned_to_enu(ekf[:, 5:8])
            return Kinematic(t_s=_t(ekf), seq=_seq(ekf), stamp_ms=_ms(ekf), pos_local_enu=pos, vel_enu=vel)
    pos = tables["POS"]
    if not pos.size:
        return Kinematic()
    if origin is None:
        origin = (float(pos[0, 1]), float(pos[0, 2]), float(pos[0, 3]))
        problems.append(f"{name}: no EKF records and no origin: positions are from the first POS")
    enu = np.array([frames.geodetic_to_enu(lat, lon, alt, origin) for lat, lon, alt in pos[:, 1:4]])
    no_velocity = np.full((pos.shape[0], 3), np.nan)
    return Kinematic(
        t_s=_t(pos), seq=_seq(pos), stamp_ms=_ms(pos), pos_local_enu=enu.reshape(-1, 3), vel_enu=no_velocity
    )


def _attitude(tables: dict[str, Array]) -> tuple[Attitudes, Setpoints]:
    att = tables["ATT"]
    t = _t(att)
    euler = frames.eulers_ned_frd_to_enu_flu(np.radians(att[:, 1:4]))
    desired = frames.eulers_ned_frd_to_enu_flu(np.radians(att[:, 4:7]))
    rate, imu = tables["RATE"], tables["IMU"]
    imu = imu[_first(imu[:, 1])]
    rates_frd = np.full((t.size, 3), np.nan)
    if rate.size:
        rates_frd = np.radians(_nearest(_t(rate), rate[:, 1:4], t))
    elif imu.size:
        rates_frd = _nearest(_t(imu), imu[:, 2:5], t)
    ctun = tables["CTUN"]
    thrust = _nearest(_t(ctun), ctun[:, 1:2], t)[:, 0] if ctun.size else np.full(t.size, np.nan)
    return (
        Attitudes(
            t_s=t,
            seq=_seq(att),
            stamp_ms=_ms(att),
            euler_enu_flu=euler,
            rates_flu=frames.body_rates_frd_to_flu(rates_frd),
        ),
        Setpoints(t_s=t, seq=_seq(att), stamp_ms=_ms(att), euler_enu_flu=desired, thrust=thrust),
    )


def _nearest(t_from: Array, values: Array, t_at: Array) -> Array:
    """values (m, k) logged at t_from (ascending), at t_at: the nearest within RATE_MATCH_S, or NaN."""
    if t_at.size == 0:
        return np.zeros((0, values.shape[1]))
    hi = np.clip(np.searchsorted(t_from, t_at), 0, t_from.size - 1)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(t_from[lo] - t_at) <= np.abs(t_from[hi] - t_at), lo, hi)
    out = values[pick].copy()
    out[np.abs(t_from[pick] - t_at) > RATE_MATCH_S] = np.nan
    return out


def _changes(events: list[tuple[float, Any]]) -> list[tuple[float, Any]]:
    """The events at which the value changes (the first one included), in time order."""
    out: list[tuple[float, Any]] = []
    for t, value in sorted(events, key=lambda e: e[0]):
        if not out or out[-1][1] != value:
            out.append((t, value))
    return out


def _mode_name(mode: float, mode_num: float) -> str:
    """Copter's name of a MODE record's number (ModeNum; Mode in logs without it)."""
    number = int(mode_num if math.isfinite(mode_num) else mode)
    return modes.COPTER_MODES.get(number, str(number))


def _modes(mode: Array) -> list[tuple[float, str]]:
    return _changes([(float(r[0]) / 1e6, _mode_name(r[1], r[2])) for r in mode])


def _armed(arm: Array, ev: Array) -> list[tuple[float, bool]]:
    events = [(float(r[0]) / 1e6, bool(r[1])) for r in arm]
    events += [(float(r[0]) / 1e6, r[1] == EV_ARMED) for r in ev if r[1] in (EV_ARMED, EV_DISARMED)]
    return _changes(events)


__all__ = ["read_dataflash"]
