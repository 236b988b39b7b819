"""Fuzzed MAVLink frames at the boundary, and a running ``quadlink fly`` flight fuzzed with
them from a second sender, for ``tests/test_fuzz.py`` and ``benchmarks/bench_fuzz.py``.

The frames are mutations of genuine pymavlink-encoded frames of the messages a flight
exchanges: bit flips, truncations, length fields that lie, random payloads under a valid CRC
(computed with the message's crc_extra, so they get past the parser), NaN / inf / huge floats
in otherwise valid frames, wrong system ids, MAVLink 1 frames, unknown ids and garbage.

What a valid frame may say is chosen so that believing it would be a bug, not a spoof that
only signing can stop: towards quadlink, a frame from the vehicle's own system id carries a
value the decode checks must refuse (NaN, inf, huge, off the earth) and comes from another
component than the autopilot's (a second counter on the autopilot's own (system, component)
is the sequence-number conflict detector's case, ``tests/test_trust.py``); a plausible one
comes from another system. Towards a vehicle, a frame addressed to it carries a value its
handlers must refuse; a plausible one is addressed to another system.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.generator.mavcrc import x25crc

from tests.flyhelp import child_pid
from tests.sitlfleet import stop

ROOT = Path(__file__).resolve().parents[1]

# Values the decode checks must refuse. 3.0e38 is finite and fits a float32 (the largest is
# 3.4e38); 1e20 m is as nonsensical a position as NaN.
SPECIAL = (math.nan, math.inf, -math.inf, 3.0e38, -3.0e38, 1.0e20, -1.0e20)
NON_FINITE = (math.nan, math.inf, -math.inf)
OUT_OF_RANGE_DEG_E7 = (2**31 - 1, -(2**31), 1_800_000_001, -1_800_000_001)  # lat/lon beyond the earth

# The ids a fleet uses (1..n) stay clear of these: a frame "from another system".
GCS_SYSID = 255  # quadlink's own; never used by the fuzzer towards quadlink (the log check tells by it)


class Rng:
    """Seeded scalars for the generator: ``random.Random`` (a numpy Generator's scalar calls
    cost ten times as much, and a million frames take millions of them)."""

    def __init__(self, seed: int) -> None:
        self._r = random.Random(seed)

    def integers(self, lo: int, hi: int) -> int:
        return self._r.randrange(lo, hi)

    def choice(self, seq: Sequence[Any]) -> Any:
        return seq[self._r.randrange(len(seq))]

    def sample(self, seq: Sequence[Any], k: int) -> list[Any]:
        return self._r.sample(list(seq), k)

    def normal(self, mu: float, sd: float, n: int) -> list[float]:
        g = self._r.gauss
        return [g(mu, sd) for _ in range(n)]

    def uniform(self, lo: float, hi: float) -> float:
        return self._r.uniform(lo, hi)

    def random(self) -> float:
        return self._r.random()

    def bytes(self, n: int) -> bytes:
        return self._r.randbytes(n)


@dataclass(frozen=True)
class Kind:
    """One message type: how to encode it from a flat list of values, plausible values, and
    which of them a receiver must check (a special value there must get the frame refused)."""

    name: str
    encode: Callable[[Any, list[Any]], Any]
    plausible: Callable[[Rng, int, int], list[Any]]  # rng, stamp_ms, target sysid
    checked_floats: tuple[int, ...] = ()
    checked_ints: tuple[int, ...] = ()  # lat/lon in degE7: out of range when special
    cls: Any = None


def _q(rng: Rng) -> list[float]:
    q = rng.normal(0.0, 1.0, 4)
    n = math.sqrt(sum(x * x for x in q)) or 1.0
    return [x / n for x in q]


def _kinds() -> dict[str, Kind]:
    def k(name: str, encode: Callable[[Any, list[Any]], Any], plausible: Any, **kw: Any) -> Kind:
        return Kind(name, encode, plausible, cls=getattr(mav, f"MAVLink_{name.lower()}_message"), **kw)

    lat0, lon0 = 473977420, 85455940
    kinds = [
        k(
            "HEARTBEAT",
            lambda e, v: e.heartbeat_encode(*v),
            lambda r, t, s: [2, 12, int(r.integers(0, 256)), int(r.integers(0, 2**32)), 4, 3],
        ),
        k(
            "LOCAL_POSITION_NED",
            lambda e, v: e.local_position_ned_encode(*v),
            lambda r, t, s: [t, *(float(x) for x in r.normal(0, 5, 6))],
            checked_floats=(1, 2, 3, 4, 5, 6),
        ),
        k(
            "ATTITUDE_QUATERNION",
            lambda e, v: e.attitude_quaternion_encode(*v[:8], v[8:12]),
            lambda r, t, s: [t, *_q(r), *(float(x) for x in r.normal(0, 0.5, 3)), 0.0, 0.0, 0.0, 0.0],
            checked_floats=(1, 2, 3, 4, 5, 6, 7),
        ),
        k(
            "ATTITUDE",
            lambda e, v: e.attitude_encode(*v),
            lambda r, t, s: [t, *(float(x) for x in r.normal(0, 0.3, 6))],
            checked_floats=(4, 5, 6),
        ),
        k(
            "COMMAND_ACK",
            lambda e, v: e.command_ack_encode(*v),
            lambda r, t, s: [
                int(r.choice([400, 176, 511, 512, 21])),
                int(r.integers(0, 10)),
                0,
                0,
                GCS_SYSID,
                191,
            ],
        ),
        k(
            "TIMESYNC",
            lambda e, v: e.timesync_encode(*v),
            lambda r, t, s: [int(r.integers(0, 2**62)), int(r.integers(0, 2**62))],
        ),
        k(
            "SYS_STATUS",
            lambda e, v: e.sys_status_encode(*v),
            lambda r, t, s: [
                int(r.integers(0, 2**32)),
                int(r.integers(0, 2**32)),
                int(r.integers(0, 2**32)),
                int(r.integers(0, 1000)),
                int(r.integers(0, 65536)),
                int(r.integers(-1, 32767)),
                int(r.integers(-1, 101)),
                0,
                0,
                0,
                0,
                0,
                0,
            ],
        ),
        k(
            "HOME_POSITION",
            lambda e, v: e.home_position_encode(*v[:6], v[6:10], *v[10:13], v[13]),
            lambda r, t, s: [
                lat0 + int(r.integers(-1000, 1000)),
                lon0 + int(r.integers(-1000, 1000)),
                488000,
                *(float(x) for x in r.normal(0, 1, 3)),
                *_q(r),
                0.0,
                0.0,
                0.0,
                t * 1000,
            ],
            checked_ints=(0, 1),
        ),
        k(
            "GLOBAL_POSITION_INT",
            lambda e, v: e.global_position_int_encode(*v),
            lambda r, t, s: [t, lat0, lon0, 488000, 0, 0, 0, 0, 0],
            checked_ints=(1, 2),
        ),
        k(
            "EXTENDED_SYS_STATE",
            lambda e, v: e.extended_sys_state_encode(*v),
            lambda r, t, s: [int(r.integers(0, 5)), int(r.integers(0, 5))],
        ),
        k(
            "SET_ATTITUDE_TARGET",
            lambda e, v: e.set_attitude_target_encode(*v[:4], v[4:8], *v[8:12]),
            lambda r, t, s: [t, s, 1, 7, *_q(r), 0.0, 0.0, 0.0, float(r.uniform(0, 1))],
            checked_floats=(4, 5, 6, 7, 11),  # q and thrust (the rates are ignored: type_mask 7)
        ),
        k(
            "COMMAND_LONG",
            lambda e, v: e.command_long_encode(*v),
            # Commands whose first parameter is required: NaN is not "absent" there.
            lambda r, t, s: [
                s,
                1,
                int(r.choice([400, 176, 511, 512])),
                0,
                *(float(x) for x in r.normal(0, 3, 7)),
            ],
            checked_floats=(4,),
        ),
        k(
            "PARAM_SET",
            lambda e, v: e.param_set_encode(*v),
            lambda r, t, s: [
                s,
                1,
                str(r.choice(["COM_OF_LOSS_T", "MPC_THR_HOVER", "GUID_OPTIONS", "NAV_RCL_ACT"])).encode(),
                r.normal(0, 3, 1)[0],
                9,
            ],
            checked_floats=(3,),
        ),
        k(
            "SET_POSITION_TARGET_LOCAL_NED",
            lambda e, v: e.set_position_target_local_ned_encode(*v),
            lambda r, t, s: [
                t,
                s,
                1,
                1,
                0b110111111000,
                *(float(x) for x in r.normal(0, 5, 3)),
                *([0.0] * 8),
            ],
            checked_floats=(5, 6, 7),
        ),
    ]
    return {x.name: x for x in kinds}


KINDS = _kinds()
# What a vehicle sends (fuzzed towards quadlink) and what a ground station sends (towards a vehicle).
FROM_VEHICLE = (
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "ATTITUDE_QUATERNION",
    "ATTITUDE",
    "COMMAND_ACK",
    "TIMESYNC",
    "SYS_STATUS",
    "HOME_POSITION",
    "GLOBAL_POSITION_INT",
    "EXTENDED_SYS_STATE",
)
FROM_GCS = ("SET_ATTITUDE_TARGET", "COMMAND_LONG", "PARAM_SET", "TIMESYNC", "SET_POSITION_TARGET_LOCAL_NED")
# Valid frames from the vehicle's own system id must carry something checked.
CHECKED_FROM_VEHICLE = tuple(n for n in FROM_VEHICLE if KINDS[n].checked_floats or KINDS[n].checked_ints)
CHECKED_FROM_GCS = tuple(n for n in FROM_GCS if KINDS[n].checked_floats)

MUTATIONS = (
    "special",  # a valid frame with NaN / inf / huge values in checked fields
    "wrong_sysid",  # a valid, plausible frame from (or to) another system
    "random_payload",  # random payload bytes under a valid CRC, from (or to) another system
    "bit_flip",
    "truncate",
    "length_lie",
    "mavlink1",  # a valid MAVLink 1 frame (special values, or another system)
    "unknown_id",
    "garbage",
    "concatenated",  # two or three of the above in one datagram
)


def frame_v2(msgid: int, payload: bytes, sysid: int, compid: int, seq: int, crc_extra: int) -> bytes:
    """A MAVLink 2 frame around payload, CRC computed with crc_extra (valid whatever the payload)."""
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFFFF, msgid >> 16
    )
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


STAMPED = {30, 31, 32, 33, 82, 84}  # ids whose payload starts with time_boot_ms
POOL_SIZE = 200


def restamp(frame: bytes, stamp_ms: int) -> bytes:
    """A MAVLink 2 frame of a STAMPED id with its time_boot_ms replaced and its CRC redone."""
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    if frame[0] != 0xFD or msgid not in STAMPED or frame[1] < 4:
        return frame
    end = 10 + frame[1]
    body = frame[1:10] + struct.pack("<I", stamp_ms & 0xFFFFFFFF) + frame[14:end]
    crc = x25crc(body)
    crc.accumulate(bytes([mav.mavlink_map[msgid].crc_extra]))
    return frame[:1] + body + struct.pack("<H", crc.crc) + frame[end + 2 :]


def frame_v1(msgid: int, payload: bytes, sysid: int, compid: int, seq: int, crc_extra: int) -> bytes:
    header = struct.pack("<BBBBBB", 0xFE, len(payload), seq & 0xFF, sysid, compid, msgid)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


@dataclass
class FrameFuzzer:
    """Seeded fuzzed frames for one fleet of n vehicles (system ids 1..n)."""

    seed: int
    n_vehicles: int = 1
    stamp_ms: int = 0  # the newest vehicle time seen: valid frames carry plausible stamps
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rng = Rng(self.seed)
        self._enc: dict[tuple[int, int], Any] = {}
        self._decoder = mav.MAVLink(None)
        self._pool: dict[tuple[Any, ...], list[bytes]] = {}

    def _encoder(self, sysid: int, compid: int) -> Any:
        e = self._enc.get((sysid, compid))
        if e is None:
            e = self._enc[(sysid, compid)] = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return e

    def _other_sysid(self, own: int) -> int:
        while True:
            s = int(self.rng.integers(0, 255))  # 0..254: never 255, quadlink's own
            if s != own:
                return s

    def _own_component(self) -> int:
        while True:  # the vehicle's system, another component than the autopilot's
            c = int(self.rng.integers(0, 256))
            if c != mav.MAV_COMP_ID_AUTOPILOT1:
                return c

    def _values(self, kind: Kind, target: int, special: bool) -> list[Any]:
        r = self.rng
        stamp = max(0, self.stamp_ms + int(r.integers(-40, 60)))
        v = kind.plausible(r, stamp, target)
        if special:
            if kind.checked_ints and (not kind.checked_floats or r.random() < 0.5):
                v[int(r.choice(kind.checked_ints))] = int(r.choice(OUT_OF_RANGE_DEG_E7))
            else:
                pool = NON_FINITE if kind.name == "PARAM_SET" else SPECIAL  # a huge value is a value
                for i in r.sample(kind.checked_floats, r.integers(1, len(kind.checked_floats) + 1)):
                    v[int(i)] = float(r.choice(pool))
            for i, x in enumerate(v):  # and sometimes the unchecked floats too
                if isinstance(x, float) and i not in kind.checked_floats and r.random() < 0.2:
                    v[i] = float(r.choice(SPECIAL))
        return v

    def _genuine(self, names: tuple[str, ...], sysid: int, compid: int, target: int, special: bool) -> bytes:
        # Encoding is most of a frame's cost: a pool of encoded frames per source, target and
        # purpose, drawn from once full, each re-stamped with the vehicle's newest time.
        key = (names, sysid if special or sysid == GCS_SYSID else -1, target, special)
        pool = self._pool.setdefault(key, [])
        if len(pool) < POOL_SIZE:
            kind = KINDS[str(self.rng.choice(names))]
            msg = kind.encode(self._encoder(sysid, compid), self._values(kind, target, special))
            frame = bytes(msg.pack(self._encoder(sysid, compid)))
            pool.append(frame)
            return frame
        return restamp(self.rng.choice(pool), max(0, self.stamp_ms + self.rng.integers(-40, 60)))

    def _random_payload(self, names: tuple[str, ...], sysid: int, compid: int, avoid: int) -> bytes:
        kind = KINDS[str(self.rng.choice(names))]
        size = kind.cls.unpacker.size
        while True:
            payload = self.rng.bytes(self.rng.integers(1, size + 1))
            seq = int(self.rng.integers(0, 256))
            frame = frame_v2(kind.cls.id, payload, sysid, compid, seq, kind.cls.crc_extra)
            # Addressed to the vehicle, random bytes could be a plausible command: another
            # target then (MAVLink 2 trims trailing zeros; the receiver pads them back).
            if "target_system" not in kind.cls.fieldnames:
                return frame
            try:
                m = self._decoder.decode(bytearray(frame))
            except Exception:
                return frame
            if getattr(m, "target_system", None) not in (0, avoid):
                return frame

    def frame(self, towards: str, vehicle: int) -> bytes:
        """One datagram towards ``quadlink`` (as if from vehicle ``vehicle``'s link) or towards
        the ``vehicle`` (as if from a ground station); vehicle is the system id (1..n). Never
        one that decodes as the vehicle's autopilot itself: a mutation whose 16-bit CRC still
        matches (1 in 65,536) would be a forged heartbeat, which only signing keeps out."""
        while True:
            data = self._frame(towards, vehicle)
            if towards != "quadlink" or not self._as_autopilot(data, vehicle):
                return data

    def _as_autopilot(self, data: bytes, vehicle: int) -> bool:
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            return False
        return any(
            m.get_type() != "BAD_DATA" and m.get_srcSystem() == vehicle and m.get_srcComponent() == 1
            for m in msgs
        )

    def _frame(self, towards: str, vehicle: int) -> bytes:
        kind = MUTATIONS[int(self.rng.integers(0, len(MUTATIONS)))]
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "concatenated":
            parts = [self._one(MUTATIONS[int(self.rng.integers(0, len(MUTATIONS) - 1))], towards, vehicle)]
            parts += [self._one(MUTATIONS[int(self.rng.integers(0, len(MUTATIONS) - 1))], towards, vehicle)]
            return b"".join(parts[: int(self.rng.integers(2, 4))])
        return self._one(kind, towards, vehicle)

    def _one(self, kind: str, towards: str, vehicle: int) -> bytes:
        r = self.rng
        to_ql = towards == "quadlink"
        names = FROM_VEHICLE if to_ql else FROM_GCS
        checked = CHECKED_FROM_VEHICLE if to_ql else CHECKED_FROM_GCS
        # A special frame: from the vehicle's system (another component) towards quadlink,
        # addressed to the vehicle from a ground station towards it.
        if to_ql:
            own_src, target = (vehicle, self._own_component()), GCS_SYSID
            other_src, other_target = (self._other_sysid(vehicle), 1), GCS_SYSID
        else:
            own_src, target = (GCS_SYSID, 190), vehicle
            other_src, other_target = (GCS_SYSID, 190), self._other_sysid(vehicle)
        if kind == "special":
            return self._genuine(checked, *own_src, target, special=True)
        if kind == "wrong_sysid":
            return self._genuine(names, *other_src, other_target, special=False)
        if kind == "random_payload":
            return self._random_payload(names, *other_src, vehicle)  # never addressed to the vehicle
        if kind == "mavlink1":
            special = r.random() < 0.5
            src, tgt = (own_src, target) if special else (other_src, other_target)
            base = self._genuine(checked if special else names, *src, tgt, special=special)
            msgid = base[7] | base[8] << 8 | base[9] << 16
            cls = mav.mavlink_map[msgid]
            payload = base[10 : 10 + base[1]]
            payload += bytes(cls.unpacker.size - len(payload))  # MAVLink 1 sends the whole payload
            return frame_v1(msgid, payload, src[0], src[1], int(r.integers(0, 256)), cls.crc_extra)
        if kind == "garbage":
            b = bytearray(r.bytes(r.integers(1, 300)))
            if b and r.random() < 0.5:
                b[0] = int(r.choice([0xFD, 0xFE]))  # looks like the start of a frame
            return bytes(b)
        # The rest mutate a genuine frame (of any kind, from either source).
        special = r.random() < 0.5
        src, tgt = (own_src, target) if special else (other_src, other_target)
        b = bytearray(self._genuine(checked if special else names, *src, tgt, special=special))
        if kind == "bit_flip":
            for _ in range(int(r.integers(1, 4))):
                b[r.integers(0, len(b))] ^= 1 << r.integers(0, 8)
        elif kind == "truncate":
            b = b[: int(r.integers(1, len(b)))]
        elif kind == "length_lie":
            b[1] = (b[1] + int(r.integers(1, 255))) & 0xFF
        elif kind == "unknown_id":
            b[7:10] = bytes([0xF0 | int(r.integers(0, 16)), int(r.integers(0, 256)), 0xEE])
            b[-2:] = r.bytes(2)
        return bytes(b)


# ----------------------------------------------------------------------------- a fuzzed flight


@dataclass
class FuzzResult:
    exit_code: int
    metrics: dict[str, Any]
    sent: dict[str, int]  # datagrams sent towards quadlink and towards the vehicles
    fuzz_sim_s: float  # simulated seconds the fuzz ran over
    fuzz_wall_s: float
    rss_max_mb: dict[str, float]  # quadlink, sitl_mock
    rss_at_start_mb: dict[str, float]
    sitl_counters: dict[int, dict[str, int]]  # vehicle index -> sitl_mock's input counters
    bad_setpoints: list[str]
    setpoints: int
    tracebacks: list[str]
    stderr_tail: str
    mutations: dict[str, int]


def _rss_mb(pid: int | None) -> float:
    if pid is None:
        return math.nan
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return math.nan
    m = re.search(r"VmRSS:\s+(\d+) kB", text)
    return int(m.group(1)) / 1024.0 if m else math.nan


def _stamps(data: bytes) -> tuple[int | None, int | None]:
    """(newest time_boot_ms in the datagram's LOCAL_POSITION_NED / SET_ATTITUDE_TARGET,
    scenario t0 from a STATUSTEXT), read from the bytes without a parser."""
    stamp = t0 = None
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        n = data[i + 1]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        payload = data[i + 10 : i + 10 + n]
        if msgid in (32, 82) and len(payload) >= 4:
            stamp = max(stamp or 0, struct.unpack_from("<I", payload)[0])
        elif msgid == 253:
            m = re.search(rb"scenario t0 (\d+) ms", payload)
            if m:
                t0 = int(m.group(1))
        i += 12 + n + (13 if data[i + 2] & 1 else 0)
    return stamp, t0


def check_setpoints(tlog: Path, max_tilt_deg: float) -> tuple[int, list[str]]:
    """Every SET_ATTITUDE_TARGET quadlink sent (system 255, component 191): finite, unit q,
    thrust 0..1, tilt within the limit. (count, problems)."""
    from quadlink.logs.tlog import read_tlog

    log = read_tlog(tlog, ["SET_ATTITUDE_TARGET"])
    col = log.columns.get("SET_ATTITUDE_TARGET")
    if col is None:
        return 0, ["no SET_ATTITUDE_TARGET in the log"]
    ours = (col.sysid == 255) & (col.compid == 191)
    q = np.asarray(col.fields["q"], dtype=np.float64)[ours]
    thrust = np.asarray(col.fields["thrust"], dtype=np.float64)[ours]
    problems = []
    finite = np.all(np.isfinite(q), axis=1) & np.isfinite(thrust)
    if not finite.all():
        problems.append(f"{int((~finite).sum())} setpoints not finite")
    norm = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norm[finite] - 1.0) > 1e-3):
        problems.append("a quaternion not of unit length")
    if np.any((thrust[finite] < 0.0) | (thrust[finite] > 1.0)):
        problems.append(f"thrust outside 0..1: {thrust[finite].min():g}..{thrust[finite].max():g}")
    # Tilt: the angle between body z and the vertical, from q (LOCAL_NED -> BODY_FRD).
    qf = q[finite] / norm[finite, None]
    cos_tilt = 1.0 - 2.0 * (qf[:, 1] ** 2 + qf[:, 2] ** 2)
    tilt = np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0)))
    if tilt.size and tilt.max() > max_tilt_deg + 0.01:
        problems.append(f"tilt {tilt.max():.2f} deg above the {max_tilt_deg:g} deg limit")
    return int(ours.sum()), problems


def _sitl_counters(log_text: str) -> dict[int, dict[str, int]]:
    out = {}
    pat = (
        r"vehicle (\d+) input: received (\d+), bad data (\d+), not for us (\d+), nonsense (\d+), "
        r"signature rejected (\d+)"
    )
    for m in re.finditer(pat, log_text):
        keys = ("received", "bad_data", "not_for_us", "nonsense", "signature_rejected")
        out[int(m.group(1))] = dict(zip(keys, (int(x) for x in m.groups()[1:]), strict=True))
    return out


def fuzz_flight(
    config: Path,
    out: Path,
    frames: int,
    seed: int,
    fuzz_sim_s: float,
    n_vehicles: int,
    max_tilt_deg: float,
    duration_s: float | None = None,
    timeout_s: float = 1800.0,
) -> FuzzResult:
    """Fly config with ``quadlink fly`` (its embedded lockstep fleet) and send ``frames``
    fuzzed datagrams over the first ``fuzz_sim_s`` simulated seconds of the mission, half to
    quadlink's ports (a second sender on each vehicle's link), half to the vehicles' own ports.
    The pace follows the vehicles' clock (read from what they and quadlink send back)."""
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "quadlink", "fly", "--config", str(config), "--out", str(out), "--quiet"]
    if duration_s is not None:
        cmd += ["--duration", f"{duration_s:g}"]
    err_path = out / "fly.stderr"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=err, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    fuzzer = FrameFuzzer(seed, n_vehicles)
    sent = {"quadlink": 0, "vehicle": 0}
    rss_max = {"quadlink": 0.0, "sitl_mock": 0.0}
    rss_start = {"quadlink": math.nan, "sitl_mock": math.nan}
    deadline = time.monotonic() + timeout_s
    base: int | None = None
    t0_ms: int | None = None
    t_ms = 0
    wall_start = wall_end = math.nan
    next_rss = 0.0
    try:
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the fuzzed flight did not end within {timeout_s:g} s")
            if base is None:
                base = _base_port(out)
                if base is not None:  # be a peer of every vehicle: it sends us its telemetry
                    for i in range(n_vehicles):
                        sock.sendto(b"\x00", ("127.0.0.1", base + max(40, n_vehicles) + i))
                time.sleep(0.05)
                continue
            select.select([sock], [], [], 0.002)
            for _ in range(2000):
                try:
                    data = sock.recv(65535)
                except (BlockingIOError, InterruptedError):
                    break
                stamp, t0 = _stamps(data)
                if stamp is not None:
                    t_ms = max(t_ms, stamp)
                if t0 is not None and t0_ms is None:
                    t0_ms = t0
            now = time.monotonic()
            if now >= next_rss:
                next_rss = now + 0.2
                child = child_pid(proc.pid)
                for name, pid in (("quadlink", proc.pid), ("sitl_mock", child)):
                    rss = _rss_mb(pid)
                    if math.isfinite(rss):
                        rss_max[name] = max(rss_max[name], rss)
                        if t0_ms is not None and math.isnan(rss_start[name]):
                            rss_start[name] = rss
            total = sent["quadlink"] + sent["vehicle"]
            if t0_ms is None or total >= frames:
                continue
            if math.isnan(wall_start):
                wall_start = now
            fuzzer.stamp_ms = t_ms
            due = min(frames, math.ceil(frames * (t_ms - t0_ms) / (fuzz_sim_s * 1000.0)))
            # Never a burst of more than a few thousand at once: a socket would drop them.
            for _ in range(min(max(0, due - total), 4000)):
                k = sent["quadlink"] + sent["vehicle"]
                vehicle = k // 2 % n_vehicles
                towards = "quadlink" if k % 2 == 0 else "vehicle"
                port = base + vehicle if towards == "quadlink" else base + max(40, n_vehicles) + vehicle
                data = fuzzer.frame(towards, vehicle + 1)
                with contextlib.suppress(OSError):  # a full buffer: that datagram is lost, as on a real link
                    sock.sendto(data, ("127.0.0.1", port))
                sent[towards] += 1
            if sent["quadlink"] + sent["vehicle"] >= frames:
                wall_end = time.monotonic()
        code = proc.wait()
    finally:
        stop(proc, signal.SIGINT, 30.0)
        sock.close()
    metrics_path = out / "metrics.json"
    metrics = json.loads(metrics_path.read_text(encoding="utf-8")) if metrics_path.exists() else {}
    tlog = out / "flight.tlog"
    count, bad = check_setpoints(tlog, max_tilt_deg) if tlog.exists() else (0, ["no flight log"])
    stderr = err_path.read_text(encoding="utf-8", errors="replace")
    sitl_log = (out / "sitl-mock.log").read_text(encoding="utf-8", errors="replace")
    tracebacks = [
        name for name, text in (("quadlink", stderr), ("sitl_mock", sitl_log)) if "Traceback" in text
    ]
    sim_s = (t_ms - t0_ms) / 1000.0 if t0_ms is not None else 0.0
    return FuzzResult(
        exit_code=code,
        metrics=metrics,
        sent=sent,
        fuzz_sim_s=min(sim_s, fuzz_sim_s),
        fuzz_wall_s=(wall_end if math.isfinite(wall_end) else time.monotonic()) - wall_start,
        rss_max_mb=rss_max,
        rss_at_start_mb=rss_start,
        sitl_counters=_sitl_counters(sitl_log),
        bad_setpoints=bad,
        setpoints=count,
        tracebacks=tracebacks,
        stderr_tail="\n".join(stderr.strip().splitlines()[-15:]),
        mutations=dict(fuzzer.counts),
    )


def _base_port(out: Path) -> int | None:
    try:
        text = (out / "sitl-mock.log").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    m = re.search(r"sitl-mock: base port (\d+)", text)
    return int(m.group(1)) if m and "sitl-mock: ready" in text else None
