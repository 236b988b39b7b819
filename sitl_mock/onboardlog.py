"""The onboard logs real autopilots write, written by the simulated ones (``--onboard-log DIR``):
a PX4 ULog (``DIR/vehicle<N>.ulg``) or an ArduPilot dataflash log (``DIR/vehicle<N>.bin``) per
vehicle, N its system id, so that the logs ``quadlink replay`` reads in tests come from a flight
the way real ones do.

Both are the real formats, readable by the real tools (pyulog and its ``ulog_info``; pymavlink's
DFReader and ``mavlogdump.py``), with the topics and messages real PX4 1.14 and Copter 4.x log,
their real names, types and units, cut down to the fields a flight review reads. Each is in the
autopilot's own frames (NED world, FRD body) and on the vehicle's boot clock: a record's
``timestamp`` / ``TimeUS`` [us] is the simulated time of the tick it describes, the clock the
vehicle's MAVLink ``time_boot_ms`` counts, so ``timestamp // 1000`` is the ``time_boot_ms`` of the
telemetry sent in that tick.

The state is logged at ``LOG_HZ`` on the telemetry tick grid, as the estimate the telemetry of
that tick carries (noise and all: the fleet draws each tick's noise once, whoever reads it, so
logging does not change what the telemetry sends); modes, arming, texts and parameters as they
change, on the tick they change. Every tick's records reach the operating system at the end of the
tick (the file is unbuffered), so a killed simulator leaves a log readable up to its last whole
record; ``OnboardLogs.close`` runs on every exit path through ``Fleet.close``.
"""

from __future__ import annotations

import math
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import numpy as np

from quadlink.errors import QuadlinkError

from . import frames

if TYPE_CHECKING:
    from .fleet import Fleet

LOG_HZ = 50.0  # state records per second
STATUS_PERIOD_S = 1.0  # PX4's vehicle_status is also logged this often without a change


class _File:
    """An unbuffered output file that gathers one tick's records and never raises into the
    simulation: a failed write (full disk) is reported once and the log stops there."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BinaryIO | None = open(path, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        self._pending = bytearray()

    def add(self, data: bytes) -> None:
        if self._file is not None:
            self._pending += data

    def flush(self) -> None:
        if self._file is None or not self._pending:
            return
        try:
            self._file.write(self._pending)
        except OSError as exc:
            print(f"sitl-mock: warning: cannot write the onboard log {self.path}: {exc}", file=sys.stderr)
            self._file.close()
            self._file = None
        self._pending.clear()

    def close(self) -> None:
        self.flush()
        if self._file is not None:
            self._file.close()
            self._file = None


# ---------------------------------------------------------------------------- ULog, the format

_ULOG_MAGIC = b"ULog\x01\x12\x35"
_ULOG_VERSION = 1
_ULOG_TYPES = {
    "int8_t": "b",
    "uint8_t": "B",
    "int16_t": "h",
    "uint16_t": "H",
    "int32_t": "i",
    "uint32_t": "I",
    "int64_t": "q",
    "uint64_t": "Q",
    "float": "f",
    "double": "d",
    "bool": "?",
    "char": "c",
}


def _ulog_field_struct(kind: str) -> str:
    """'float[4]' -> '4f'."""
    base, _, count = kind.partition("[")
    return f"{count.rstrip(']')}{_ULOG_TYPES[base]}" if count else _ULOG_TYPES[base]


def _ulog_message(kind: str, payload: bytes) -> bytes:
    """One ULog message: uint16 payload size, uint8 type ('F', 'I', 'D', ...), the payload."""
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog_key_value(key: str, value: str | int | float, int_type: str = "int32_t") -> bytes:
    """The payload of an INFO or PARAMETER message: uint8 key length, 'type name', value."""
    if isinstance(value, str):
        raw = value.encode()
        typed, data = f"char[{len(raw)}] {key}", raw
    elif isinstance(value, int):
        typed, data = f"{int_type} {key}", struct.pack("<" + _ULOG_TYPES[int_type], value)
    else:
        typed, data = f"float {key}", struct.pack("<f", value)
    return bytes([len(typed)]) + typed.encode() + data


class ULogWriter:
    """A ULog file (PX4's "ULog File Format", version 1): the header, the definitions (flag
    bits, formats, info, parameters), the subscriptions, then DATA and LOGGING messages.

    ``topics`` maps each topic to its fields, ``(type, name)`` in C types as the format
    messages spell them ("uint64_t", "float[4]", "bool"); the first field is ``timestamp``.
    Each topic is logged once (multi id 0), its message id its place in ``topics``."""

    def __init__(
        self,
        path: Path,
        t_us: int,
        topics: dict[str, list[tuple[str, str]]],
        info: dict[str, str | int],
        params: dict[str, int | float],
    ) -> None:
        self.file = _File(path)
        out = bytearray(_ULOG_MAGIC + bytes([_ULOG_VERSION]) + struct.pack("<Q", t_us))
        out += _ulog_message("B", bytes(40))  # no compat/incompat flags, nothing appended
        for name, fields in topics.items():
            out += _ulog_message("F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode())
        for key, value in info.items():  # integers: ver_sw_release and the like, unsigned
            out += _ulog_message("I", _ulog_key_value(key, value, "uint32_t"))
        for key, param in params.items():
            out += _ulog_message("P", _ulog_key_value(key, param))
        self._topics: dict[str, tuple[int, struct.Struct]] = {}
        for msg_id, (name, fields) in enumerate(topics.items()):
            out += _ulog_message("A", struct.pack("<BH", 0, msg_id) + name.encode())
            layout = "<" + "".join(_ulog_field_struct(t) for t, _ in fields)
            self._topics[name] = (msg_id, struct.Struct(layout))
        self.file.add(bytes(out))

    def data(self, topic: str, *values: float | int | bool) -> None:
        """A DATA message; ``values`` in field order, arrays flattened, timestamp first [us]."""
        msg_id, layout = self._topics[topic]
        self.file.add(_ulog_message("D", struct.pack("<H", msg_id) + layout.pack(*values)))

    def text(self, t_us: int, severity: int, text: str) -> None:
        """A LOGGING message; ``severity`` as MAVLink's (0 emergency .. 7 debug), which PX4
        writes as the ASCII digit of the same Linux log level."""
        level = ord("0") + min(max(int(severity), 0), 7)
        self.file.add(_ulog_message("L", struct.pack("<BQ", level, t_us) + text.encode()))

    def param(self, key: str, value: int | float) -> None:
        """A changed parameter (a PARAMETER message in the data section)."""
        self.file.add(_ulog_message("P", _ulog_key_value(key, value)))


# ---------------------------------------------------------------------------- dataflash, the format

_DF_HEAD = b"\xa3\x95"
_DF_FMT_TYPE = 128
# Format characters (ArduPilot's AP_Logger): struct code and the scale from the value a reader
# gets back (degrees, metres, ...) to the stored integer.
_DF_TYPES: dict[str, tuple[str, float | None]] = {
    "b": ("b", None),
    "B": ("B", None),
    "h": ("h", None),
    "H": ("H", None),
    "i": ("i", None),
    "I": ("I", None),
    "q": ("q", None),
    "Q": ("Q", None),
    "f": ("f", None),
    "d": ("d", None),
    "n": ("4s", None),
    "N": ("16s", None),
    "Z": ("64s", None),
    "c": ("h", 100.0),  # centi-units
    "C": ("H", 100.0),
    "e": ("i", 100.0),
    "E": ("I", 100.0),
    "L": ("i", 1e7),  # latitude / longitude, 1e-7 degrees
    "M": ("B", None),  # flight mode number
}


_INT_RANGE = {
    c: (-(1 << (8 * n - 1)), (1 << (8 * n - 1)) - 1) for c, n in zip("bhiq", (1, 2, 4, 8), strict=True)
}
_INT_RANGE.update({c: (0, (1 << (8 * n)) - 1) for c, n in zip("BHIQ", (1, 2, 4, 8), strict=True)})


def _df_int(value: float, code: str) -> int:
    """A value rounded into an integer field, clamped to what it holds (NaN: 0): a runaway
    vehicle's numbers must not stop the simulation."""
    if not math.isfinite(value):
        return 0
    lo, hi = _INT_RANGE[code]
    return min(max(round(value), lo), hi)


@dataclass(frozen=True)
class _DfMessage:
    type_id: int
    layout: struct.Struct
    formats: str


class DataflashWriter:
    """An ArduPilot dataflash log (``.bin``): FMT records (FMT's own first), then records of
    ``0xA3 0x95 type`` and the packed fields. ``messages`` maps each name to (type id,
    format characters, comma-separated column names)."""

    def __init__(self, path: Path, messages: dict[str, tuple[int, str, str]]) -> None:
        self.file = _File(path)
        self._messages: dict[str, _DfMessage] = {}
        self._define("FMT", _DF_FMT_TYPE, "BBnNZ", "Type,Length,Name,Format,Columns")
        for name, (type_id, formats, columns) in messages.items():
            self._define(name, type_id, formats, columns)

    def _define(self, name: str, type_id: int, formats: str, columns: str) -> None:
        layout = struct.Struct("<" + "".join(_DF_TYPES[c][0] for c in formats))
        self._messages[name] = _DfMessage(type_id, layout, formats)
        self.write("FMT", type_id, 3 + layout.size, name, formats, columns)

    def write(self, name: str, *values: float | int | str) -> None:
        """One record; values in column order and in the units a reader gets back (degrees,
        not centidegrees; degrees of latitude, not 1e-7): scaled into the stored integers here."""
        m = self._messages[name]
        packed: list[float | int | bytes] = []
        for c, v in zip(m.formats, values, strict=True):
            code, scale = _DF_TYPES[c]
            if isinstance(v, str):
                packed.append(v.encode()[: struct.calcsize(code)])
            elif code in _INT_RANGE:
                packed.append(_df_int(float(v) * (scale or 1.0), code))
            else:
                packed.append(float(v))
        self.file.add(_DF_HEAD + bytes([m.type_id]) + m.layout.pack(*packed))


# ---------------------------------------------------------------------------- what is logged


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


# PX4 1.14's vehicle_status.nav_state of sitl_mock's (MAVSDK-style) mode names.
PX4_NAV_STATE = {
    "MANUAL": 0,
    "ALTCTL": 1,
    "POSCTL": 2,
    "AUTO.MISSION": 3,
    "AUTO.LOITER": 4,
    "AUTO.RTL": 5,
    "OFFBOARD": 14,
    "STABILIZED": 15,
    "AUTO.TAKEOFF": 17,
    "AUTO.LAND": 18,
}
PX4_ARMING_STATE = {False: 1, True: 2}  # ARMING_STATE_DISARMED (STANDBY before 1.14), _ARMED

# PX4 1.14 topics, fields in the order and with the types of the real message definitions,
# cut down to what a flight review reads.
PX4_TOPICS: dict[str, list[tuple[str, str]]] = {
    "vehicle_local_position": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("uint64_t", "ref_timestamp"),
        ("double", "ref_lat"),
        ("double", "ref_lon"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "vx"),
        ("float", "vy"),
        ("float", "vz"),
        ("float", "z_deriv"),
        ("float", "heading"),
        ("float", "ref_alt"),
        ("bool", "xy_valid"),
        ("bool", "z_valid"),
        ("bool", "v_xy_valid"),
        ("bool", "v_z_valid"),
        ("bool", "xy_global"),
        ("bool", "z_global"),
    ],
    "vehicle_attitude": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[4]", "q"),
        ("float[4]", "delta_q_reset"),
        ("uint8_t", "quat_reset_counter"),
    ],
    "vehicle_angular_velocity": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[3]", "xyz"),
    ],
    "vehicle_attitude_setpoint": [
        ("uint64_t", "timestamp"),
        ("float", "roll_body"),
        ("float", "pitch_body"),
        ("float", "yaw_body"),
        ("float", "yaw_sp_move_rate"),
        ("float[4]", "q_d"),
        ("float[3]", "thrust_body"),
        ("bool", "reset_integral"),
        ("bool", "fw_control_yaw_wheel"),
    ],
    "vehicle_status": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "armed_time"),
        ("uint64_t", "takeoff_time"),
        ("uint64_t", "nav_state_timestamp"),
        ("uint8_t", "arming_state"),
        ("uint8_t", "nav_state_user_intention"),
        ("uint8_t", "nav_state"),
        ("uint8_t", "vehicle_type"),
        ("bool", "failsafe"),
        ("uint8_t", "system_type"),
        ("uint8_t", "system_id"),
        ("uint8_t", "component_id"),
    ],
    "vehicle_global_position": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("double", "lat"),
        ("double", "lon"),
        ("float", "alt"),
        ("float", "eph"),
        ("float", "epv"),
    ],
    "home_position": [
        ("uint64_t", "timestamp"),
        ("double", "lat"),
        ("double", "lon"),
        ("float", "alt"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "yaw"),
        ("bool", "valid_alt"),
        ("bool", "valid_hpos"),
        ("bool", "valid_lpos"),
        ("bool", "manual_home"),
    ],
}


class Px4Log:
    """One PX4 vehicle's ULog."""

    def __init__(
        self,
        path: Path,
        t_us: int,
        sysid: int,
        params: dict[str, int | float],
        home: tuple[float, float, float],
    ) -> None:
        info: dict[str, str | int] = {
            "sys_name": "PX4",
            "ver_hw": "PX4_SITL",
            "ver_sw": "sitl_mock",
            "ver_sw_release": 0x010E00FF,  # v1.14.0, release
            "sys_os_name": "Linux",
        }
        self.log = ULogWriter(path, t_us, PX4_TOPICS, info, params)
        self.sysid = sysid
        self.home = home
        self._armed_time = 0
        self._nav_state_time = t_us
        self._last: Status | None = None
        self._home_written = False

    def sample(self, s: Sample) -> None:
        t = s.t_us
        lat0, lon0, alt0 = self.home
        if not self._home_written:
            self._home_written = True
            self.log.data("home_position", t, lat0, lon0, alt0, 0.0, 0.0, 0.0, 0.0, True, True, True, False)
        (x, y, z), (vx, vy, vz) = s.pos_ned, s.vel_ned
        ok = (True,) * 6
        self.log.data(
            "vehicle_local_position", t, t, 0, lat0, lon0, x, y, z, vx, vy, vz, vz, s.euler_ned[2], alt0, *ok
        )
        self.log.data("vehicle_attitude", t, t, *s.quat, 0.0, 0.0, 0.0, 0.0, 0)
        self.log.data("vehicle_angular_velocity", t, t, *s.rates_frd)
        # Multicopters: thrust along body -z, so thrust_body[2] is minus the throttle demand.
        thrust_body = (0.0, 0.0, -s.sp_thrust)
        self.log.data(
            "vehicle_attitude_setpoint", t, *s.sp_euler_ned, 0.0, *s.sp_quat, *thrust_body, False, False
        )
        self.log.data("vehicle_global_position", t, t, s.lat_deg, s.lon_deg, s.alt_m, 0.3, 0.4)

    def status(self, st: Status) -> None:
        last = self._last
        if st.armed and (last is None or not last.armed):
            self._armed_time = st.t_us
        if last is None or st.mode != last.mode:
            self._nav_state_time = st.t_us
        self._last = st
        nav = PX4_NAV_STATE.get(st.mode, 4)
        self.log.data(
            "vehicle_status",
            st.t_us,
            self._armed_time if st.armed else 0,
            0,
            self._nav_state_time,
            PX4_ARMING_STATE[st.armed],
            nav,
            nav,
            1,  # VEHICLE_TYPE_ROTARY_WING
            st.failsafe,
            2,  # MAV_TYPE_QUADROTOR
            self.sysid,
            1,
        )

    def text(self, t_us: int, severity: int, text: str) -> None:
        self.log.text(t_us, severity, text)

    def param(self, t_us: int, name: str, value: int | float) -> None:
        self.log.param(name, value)

    def flush(self) -> None:
        self.log.file.flush()

    def close(self) -> None:
        self.log.file.close()


# Copter 4.x messages: (type id, format, columns), ids as Copter's where they are fixed.
ARDUPILOT_MESSAGES: dict[str, tuple[int, str, str]] = {
    "PARM": (64, "QNff", "TimeUS,Name,Value,Default"),
    "MSG": (91, "QZ", "TimeUS,Message"),
    "MODE": (92, "QMBB", "TimeUS,Mode,ModeNum,Rsn"),
    "EV": (93, "QB", "TimeUS,Id"),
    "ARM": (94, "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method"),
    "ORGN": (95, "QBLLe", "TimeUS,Type,Lat,Lng,Alt"),
    "ATT": (96, "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    "RATE": (97, "Qfffffffffffff", "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut,AOutSlew"),
    "POS": (98, "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt"),
    "XKF1": (99, "QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    "CTUN": (100, "Qffffffefffhh", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt"),
}
EV_ARMED, EV_DISARMED = 10, 11  # Copter's LogEvent ids
MODE_REASON_GCS_COMMAND = 2  # ModeReason::GCS_COMMAND
ARM_METHOD_MAVLINK = 1  # AP_Arming::Method::MAVLINK


class ArduPilotLog:
    """One Copter vehicle's dataflash log."""

    def __init__(
        self,
        path: Path,
        t_us: int,
        params: dict[str, int | float],
        home: tuple[float, float, float],
    ) -> None:
        self.log = DataflashWriter(path, ARDUPILOT_MESSAGES)
        self.home = home
        self._last: Status | None = None
        self._defaults = dict(params)
        self._hover = float(params.get("MOT_THST_HOVER", 0.39))
        for text in ("ArduCopter V4.5.0 (sitl_mock)", "Frame: QUAD/X"):
            self.log.write("MSG", t_us, text)
        for name, value in params.items():
            self.log.write("PARM", t_us, name, float(value), float(value))
        lat, lon, alt = home
        for origin_type in (0, 1):  # the EKF origin, then home: the same point here
            self.log.write("ORGN", t_us, origin_type, lat, lon, alt)

    def sample(self, s: Sample) -> None:
        t = s.t_us
        roll, pitch, yaw = (math.degrees(a) for a in s.euler_ned)
        d_roll, d_pitch, d_yaw = (math.degrees(a) for a in s.sp_euler_ned)
        self.log.write("ATT", t, d_roll, roll, d_pitch, pitch, d_yaw % 360.0, yaw % 360.0, 0.0, 0.0, 3)
        p, q, r = (math.degrees(w) for w in s.rates_frd)
        nan = math.nan  # the rate loop's targets and outputs: not simulated
        self.log.write("RATE", t, nan, p, nan, nan, q, nan, nan, r, nan, nan, nan, s.sp_thrust, nan)
        height = -s.pos_ned[2]
        self.log.write("POS", t, s.lat_deg, s.lon_deg, s.alt_m, height, height)
        (pn, pe, pd), (vn, ve, vd) = s.pos_ned, s.vel_ned
        ekf = (t, 0, roll, pitch, yaw % 360.0, vn, ve, vd, vd, pn, pe, pd, 0.0, 0.0, 0.0, self.home[2])
        self.log.write("XKF1", *ekf)
        thr = s.sp_thrust
        ctun = (thr, 0.0, thr, self._hover, height, height, height, 0.0, 0.0, 0.0, 0, -vd * 100.0)
        self.log.write("CTUN", t, *ctun)

    def status(self, st: Status) -> None:
        last = self._last
        self._last = st
        if last is None or st.mode != last.mode:
            reason = MODE_REASON_GCS_COMMAND if last is not None and not st.failsafe else 0
            self.log.write("MODE", st.t_us, st.custom_mode, st.custom_mode, reason)
        if last is not None and st.armed != last.armed:
            self.log.write("EV", st.t_us, EV_ARMED if st.armed else EV_DISARMED)
            self.log.write("ARM", st.t_us, int(st.armed), 0, 0, ARM_METHOD_MAVLINK)

    def text(self, t_us: int, severity: int, text: str) -> None:
        self.log.write("MSG", t_us, text)

    def param(self, t_us: int, name: str, value: int | float) -> None:
        self.log.write("PARM", t_us, name, float(value), float(self._defaults.get(name, math.nan)))

    def flush(self) -> None:
        self.log.file.flush()

    def close(self) -> None:
        self.log.file.close()


# ---------------------------------------------------------------------------- the fleet's logs


class OnboardLogs:
    """Every vehicle's onboard log, fed by the fleet once per tick (``tick``)."""

    def __init__(self, directory: str | Path, fleet: Fleet) -> None:
        folder = Path(directory)
        self.every = max(1, round(fleet.cfg.tick_hz / LOG_HZ))  # ticks between state records
        self.logs: list[Px4Log | ArduPilotLog] = []
        self._params: list[dict[str, float]] = []
        self._status: list[tuple[bool, str, bool] | None] = [None] * len(fleet.autopilots)
        self._status_due = 0.0
        t_us = _us(fleet.t)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            for i, ap in enumerate(fleet.autopilots):
                sysid = i + 1
                params = {k: round(v) if k in ap.personality.int_params else v for k, v in ap.params.items()}
                home = fleet.geodetic(fleet.spawn[i])
                home_deg = (home[0] * 1e-7, home[1] * 1e-7, home[2])
                if ap.personality.name == "px4":
                    self.logs.append(Px4Log(folder / f"vehicle{sysid}.ulg", t_us, sysid, params, home_deg))
                else:
                    self.logs.append(ArduPilotLog(folder / f"vehicle{sysid}.bin", t_us, params, home_deg))
                self._params.append(dict(ap.params))
        except OSError as exc:
            self.close()
            raise QuadlinkError(
                f"--onboard-log {folder}: cannot write there ({exc.strerror or exc})"
            ) from None
        self._record_status(fleet)
        self.flush()

    def tick(self, fleet: Fleet) -> None:
        """Log what happened in the tick just stepped: texts, mode and arming changes, and on
        every ``every``-th tick the state and any changed parameters."""
        t_us = _us(fleet.t)
        for i, ap in enumerate(fleet.autopilots):
            for severity, text in ap.statustext:  # sent (and cleared) by the telemetry after this
                self.logs[i].text(t_us, severity, text)
        self._record_status(fleet)
        if fleet.ticks % self.every == 0:
            for i, ap in enumerate(fleet.autopilots):
                self.logs[i].sample(_sample(fleet, i, t_us))
                if ap.params != self._params[i]:
                    for name, value in ap.params.items():
                        if self._params[i].get(name) != value:
                            is_int = name in ap.personality.int_params
                            self.logs[i].param(t_us, name, round(value) if is_int else value)
                    self._params[i] = dict(ap.params)
        self.flush()

    def _record_status(self, fleet: Fleet) -> None:
        t_us = _us(fleet.t)
        periodic = fleet.t + 1e-9 >= self._status_due
        if periodic:
            self._status_due = fleet.t + STATUS_PERIOD_S
        for i, ap in enumerate(fleet.autopilots):
            key = (ap.armed, ap.mode, bool(ap.failsafe))  # compared every tick: kept cheap
            if key != self._status[i] or (periodic and isinstance(self.logs[i], Px4Log)):
                self.logs[i].status(Status(t_us, ap.armed, ap.mode, ap.custom_mode, bool(ap.failsafe)))
                self._status[i] = key

    def flush(self) -> None:
        for log in self.logs:
            log.flush()

    def close(self) -> None:
        for log in self.logs:
            log.close()


def _us(t_s: float) -> int:
    return round(t_s * 1e6)


def _sample(fleet: Fleet, i: int, t_us: int) -> Sample:
    """Vehicle i as its telemetry reports it this tick (``Fleet._kinematics``, noise and all)."""
    k = fleet._kinematics(i)
    sp_euler = frames.euler_enu_flu_to_ned_frd(*(float(c) for c in fleet.state.sp_eta[i]))
    thrust = fleet.throttle_setpoint(i)
    lat, lon, alt = fleet.geodetic(np.array(k.pos_enu))
    return Sample(
        t_us=t_us,
        pos_ned=k.pos_ned,
        vel_ned=k.vel_ned,
        euler_ned=k.euler,
        quat=k.quat,
        rates_frd=k.rates_frd,
        sp_euler_ned=sp_euler,
        sp_quat=frames.quat_of_euler(*sp_euler),
        sp_thrust=min(1.0, thrust),
        lat_deg=lat * 1e-7,
        lon_deg=lon * 1e-7,
        alt_m=alt,
    )


__all__ = ["LOG_HZ", "DataflashWriter", "OnboardLogs", "ULogWriter"]
