"""Read speed of quadlink's tlog reader against pymavlink's mavlogdump.py.

Run: python benchmarks/bench_replay.py [--minutes 30] [--vehicles 7] [--keep PATH]

The log is made like a ``quadlink fly`` log of a formation on a circle: per vehicle (sysid
1..N, compid 1) LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 50 Hz, GLOBAL_POSITION_INT at
5 Hz, HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE and TIMESYNC at 1 Hz; from the controller
(sysid 255, compid 191) SET_ATTITUDE_TARGET and the DEBUG_FLOAT_ARRAY "ql_ctl" signals at
50 Hz per vehicle, a TIMESYNC request per vehicle and a HEARTBEAT at 1 Hz. It is the same
for the same arguments (seeded) and is kept under the temp dir, keyed by them, for the next
run (or at --keep PATH).

Rows: ``read_tlog`` decoding every message type; ``read_tlog`` decoding only the types
quadlink's replay uses (it still reads and counts every message); and mavlogdump.py in a
subprocess, printing one line per message (``--no-bad-data``: no BAD_DATA lines), its lines
counted. Messages/s is the file's message count over the time. The figures leave numba's
first-call cost out (a small log is read first); it is reported on its own, both with
numba's on-disk cache as it is and with an empty one (the cold compile a first install
pays).

A row is a name and a callable returning the number of messages it read: add one to
``rows()``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.logs.tlog import read_tlog
from quadlink.logs.tlog_flight import read_flight_tlog

GENERATOR_VERSION = 1  # bump when the generated log changes: the cache key
BASELINE = "mavlogdump.py"
REPLAY_TYPES = [
    "LOCAL_POSITION_NED",
    "ATTITUDE_QUATERNION",
    "ATTITUDE",
    "SET_ATTITUDE_TARGET",
    "ATTITUDE_TARGET",
    "HEARTBEAT",
    "STATUSTEXT",
    "DEBUG_FLOAT_ARRAY",
    "GLOBAL_POSITION_INT",
    "HOME_POSITION",
    "TIMESYNC",
    "SYS_STATUS",
]
T0_US = 1_735_689_600_000_000  # 2025-01-01T00:00:00Z
CONTROLLER = (255, 191)
RADIUS_M = 5.0
PERIOD_S = 30.0  # once round the circle
ALTITUDE_M = 2.5
ORIGIN_DEG = (47.397742, 8.545594)  # PX4's SITL home, Zurich
SIGNALS = 29  # DEBUG_FLOAT_ARRAY floats quadlink fills (codec.SIGNAL_FIELDS); the rest stay zero


# --- the log ---------------------------------------------------------------------------


@dataclass
class Stream:
    """Messages of one type from one sender: time stamps and field values by name."""

    name: str
    sysid: int
    compid: int
    t_us: NDArray[np.int64]  # (m,) [us since the unix epoch]
    values: dict[str, Any]  # field -> (m,) or (m, k) array (or a scalar for every message)


_NUMPY_OF_STRUCT = {"d": "<f8", "f": "<f4", "Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4"}
_NUMPY_OF_STRUCT |= {"H": "<u2", "h": "<i2", "B": "u1", "b": "i1"}


def _dtype(cls: Any) -> np.dtype[Any]:
    """A message's payload as numpy sees it, from pymavlink's struct format (wire order)."""
    import re

    formats: list[Any] = []
    for count, kind in re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format[1:]):
        if kind == "s":
            formats.append(f"S{count or 1}")
        else:
            base = np.dtype(_NUMPY_OF_STRUCT[kind])
            formats.append((base, (int(count),)) if count else base)
    dtype = np.dtype({"names": list(cls.ordered_fieldnames), "formats": formats})
    assert dtype.itemsize == cls.unpacker.size, cls.msgname
    return dtype


def _class(name: str) -> Any:
    return mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")]


def _payloads(stream: Stream) -> NDArray[np.uint8]:
    """(m, full payload length) the stream's payloads, untruncated."""
    cls = _class(stream.name)
    table = np.zeros(stream.t_us.shape[0], _dtype(cls))
    for key, value in stream.values.items():
        table[key] = value
    return table.view(np.uint8).reshape(table.shape[0], -1)


def _ticks(rng: np.random.Generator, seconds: float, hz: float) -> NDArray[np.int64]:
    """Send times of a stream at ``hz`` with a random phase and a little jitter [us]."""
    period = 1e6 / hz
    n = int(seconds * hz)
    base = T0_US + rng.uniform(0, period) + np.arange(n) * period
    return (base + rng.uniform(0, 300, n)).astype(np.int64)


def _circle(t_s: NDArray[np.float64], i: int, vehicles: int) -> dict[str, NDArray[np.float64]]:
    """Vehicle ``i``'s place on the formation's circle: NED position [m], velocity [m/s],
    yaw [rad] (tangent to the circle), with a small wobble of roll and pitch [rad]."""
    w = 2 * np.pi / PERIOD_S
    a = w * t_s + 2 * np.pi * i / vehicles
    return {
        "x": RADIUS_M * np.cos(a),
        "y": RADIUS_M * np.sin(a),
        "z": np.full_like(a, -ALTITUDE_M) + 0.05 * np.sin(3 * a),
        "vx": -RADIUS_M * w * np.sin(a),
        "vy": RADIUS_M * w * np.cos(a),
        "vz": 0.15 * w * np.cos(3 * a),
        "yaw": np.mod(a + np.pi / 2 + np.pi, 2 * np.pi) - np.pi,
        "roll": 0.05 * np.sin(a + i),
        "pitch": 0.04 * np.cos(2 * a - i),
    }


def _quaternion(roll: Any, pitch: Any, yaw: Any) -> NDArray[np.float64]:
    """(m, 4) w, x, y, z of the ZYX Euler angles."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )


def _boot_ms(ts: NDArray[np.float64]) -> NDArray[np.uint32]:
    """time_boot_ms of a vehicle that booted a while before the log starts."""
    return (ts * 1000 + 12_345).astype(np.uint32)


def _vehicle_streams(rng: np.random.Generator, seconds: float, i: int, vehicles: int) -> list[Stream]:
    sysid = i + 1
    out: list[Stream] = []

    def at(hz: float) -> tuple[NDArray[np.int64], NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        t = _ticks(rng, seconds, hz)
        ts = (t - T0_US) / 1e6
        return t, ts, _circle(ts, i, vehicles)

    t, ts, c = at(50)
    noise = rng.normal(0, 0.01, (t.shape[0], 3))
    pos = {k: c[k] + noise[:, j] for j, k in enumerate("xyz")}
    out.append(
        Stream(
            "LOCAL_POSITION_NED",
            sysid,
            1,
            t,
            {"time_boot_ms": _boot_ms(ts), **pos, "vx": c["vx"], "vy": c["vy"], "vz": c["vz"]},
        )
    )
    t, ts, c = at(50)
    q = _quaternion(c["roll"], c["pitch"], c["yaw"])
    rates = {"rollspeed": np.gradient(c["roll"], ts), "pitchspeed": np.gradient(c["pitch"], ts)}
    out.append(
        Stream(
            "ATTITUDE_QUATERNION",
            sysid,
            1,
            t,
            {
                "time_boot_ms": _boot_ms(ts),
                "q1": q[:, 0],
                "q2": q[:, 1],
                "q3": q[:, 2],
                "q4": q[:, 3],
                **rates,
                "yawspeed": 2 * np.pi / PERIOD_S,
            },
        )
    )
    t, ts, _ = at(1)
    out.append(
        Stream(
            "HEARTBEAT",
            sysid,
            1,
            t,
            {
                "type": 2,
                "autopilot": 12,
                "base_mode": 157,
                "custom_mode": 6 << 16,
                "system_status": 4,
                "mavlink_version": 3,
            },
        )
    )
    t, ts, _ = at(1)
    volts = (16_800 - 2000 * ts / max(seconds, 1.0)).astype(np.uint16)
    out.append(
        Stream(
            "SYS_STATUS",
            sysid,
            1,
            t,
            {
                "onboard_control_sensors_present": 0x3FFFFF,
                "onboard_control_sensors_enabled": 0x3FFFFF,
                "onboard_control_sensors_health": 0x3FFFFF,
                "load": 250,
                "voltage_battery": volts,
                "current_battery": 1500,
                "battery_remaining": (100 - 60 * ts / max(seconds, 1.0)).astype(np.int8),
                "drop_rate_comm": 0,
            },
        )
    )
    t, ts, _ = at(1)
    out.append(Stream("EXTENDED_SYS_STATE", sysid, 1, t, {"vtol_state": 0, "landed_state": 2}))
    t, ts, c = at(5)
    lat = ORIGIN_DEG[0] + np.degrees(c["x"] / 6_378_137.0)
    lon = ORIGIN_DEG[1] + np.degrees(c["y"] / (6_378_137.0 * np.cos(np.radians(ORIGIN_DEG[0]))))
    hdg = (np.degrees(np.mod(c["yaw"], 2 * np.pi)) * 100).astype(np.uint16)
    out.append(
        Stream(
            "GLOBAL_POSITION_INT",
            sysid,
            1,
            t,
            {
                "time_boot_ms": _boot_ms(ts),
                "lat": (lat * 1e7).astype(np.int32),
                "lon": (lon * 1e7).astype(np.int32),
                "alt": (488_000 - c["z"] * 1000).astype(np.int32),
                "relative_alt": (-c["z"] * 1000).astype(np.int32),
                "vx": (c["vx"] * 100).astype(np.int16),
                "vy": (c["vy"] * 100).astype(np.int16),
                "vz": (c["vz"] * 100).astype(np.int16),
                "hdg": hdg,
            },
        )
    )
    t, ts, _ = at(1)
    out.append(
        Stream(
            "TIMESYNC",
            sysid,
            1,
            t,
            {"tc1": (ts * 1e9).astype(np.int64) + 12_345_000_000, "ts1": t * 1000 - 4_000_000},
        )
    )
    return out


def _controller_streams(rng: np.random.Generator, seconds: float, vehicles: int) -> list[Stream]:
    out: list[Stream] = []
    for i in range(vehicles):
        t = _ticks(rng, seconds, 50)
        ts = (t - T0_US) / 1e6
        c = _circle(ts, i, vehicles)
        q = _quaternion(c["roll"] * 1.1, c["pitch"] * 1.1, c["yaw"])
        thrust = 0.55 + 0.02 * np.sin(ts * 2.0 + i) + rng.normal(0, 0.005, t.shape[0])
        out.append(
            Stream(
                "SET_ATTITUDE_TARGET",
                *CONTROLLER,
                t,
                {
                    "time_boot_ms": ((t - T0_US) // 1000).astype(np.uint32),
                    "target_system": i + 1,
                    "target_component": 1,
                    "type_mask": 7,
                    "q": q,
                    "thrust": thrust,
                },
            )
        )
        t = _ticks(rng, seconds, 50)
        signals = np.zeros((t.shape[0], 58), np.float32)
        signals[:, :SIGNALS] = rng.normal(0, 0.3, (t.shape[0], SIGNALS))
        signals[:, 0] = (t - T0_US) / 1e6
        out.append(
            Stream(
                "DEBUG_FLOAT_ARRAY",
                *CONTROLLER,
                t,
                {"time_usec": t - T0_US, "name": b"ql_ctl", "array_id": i, "data": signals},
            )
        )
        t = _ticks(rng, seconds, 1)
        out.append(Stream("TIMESYNC", *CONTROLLER, t, {"tc1": 0, "ts1": t * 1000}))
    t = _ticks(rng, seconds, 1)
    out.append(
        Stream(
            "HEARTBEAT", *CONTROLLER, t, {"type": 6, "autopilot": 8, "system_status": 4, "mavlink_version": 3}
        )
    )
    return out


def _crc_table() -> NDArray[np.int64]:
    """X.25, MAVLink's CRC (reflected polynomial 0x8408), a table step per byte."""
    table = np.zeros(256, np.int64)
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table[b] = crc
    return table


_CRC_TABLE = _crc_table()


@numba.njit(cache=True)
def _frame(
    t_us: Any, flat: Any, start: Any, size: Any, msgid: Any, extra: Any, source: Any, table: Any
) -> Any:
    """The tlog of the messages in this order: MAVLink 2, unsigned, payloads truncated of their
    trailing zeros as the protocol wants, a sequence number per sender."""
    m = t_us.shape[0]
    seq = np.zeros(1 << 16, np.int64)
    out = np.empty(int(np.sum(size)) + m * 20, np.uint8)
    p = 0
    for i in range(m):
        a = start[i]
        n = size[i]
        while n > 1 and flat[a + n - 1] == 0:
            n -= 1
        t = t_us[i]
        for j in range(8):
            out[p + j] = (t >> (56 - 8 * j)) & 0xFF
        src = source[i]
        mid = msgid[i]
        hdr = (0xFD, n, 0, 0, seq[src] & 0xFF, src >> 8, src & 0xFF, mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16)
        seq[src] += 1
        q = p + 8
        for j in range(10):
            out[q + j] = hdr[j]
        for j in range(n):
            out[q + 10 + j] = flat[a + j]
        crc = 0xFFFF
        for j in range(q + 1, q + 10 + n):
            crc = (crc >> 8) ^ table[(crc ^ np.int64(out[j])) & 0xFF]
        crc = (crc >> 8) ^ table[(crc ^ extra[i]) & 0xFF]
        out[q + 10 + n] = crc & 0xFF
        out[q + 11 + n] = crc >> 8
        p = q + 12 + n
    return out[:p]


def generate(path: Path, minutes: float, vehicles: int, seed: int = 1) -> int:
    """Write the benchmark's log to ``path``; the number of messages in it."""
    rng = np.random.default_rng(seed)
    seconds = minutes * 60.0
    streams = _controller_streams(rng, seconds, vehicles)
    for i in range(vehicles):
        streams += _vehicle_streams(rng, seconds, i, vehicles)
    payloads = [_payloads(s) for s in streams]
    sizes = [p.shape[1] for p in payloads]
    flat = np.concatenate([p.reshape(-1) for p in payloads])
    ends = np.cumsum([p.size for p in payloads])
    start = np.concatenate(
        [e - p.size + np.arange(p.shape[0]) * p.shape[1] for e, p in zip(ends, payloads, strict=True)]
    )

    def each(f: Callable[[Stream, int], Any], dtype: Any) -> NDArray[Any]:
        return np.concatenate([np.full(s.t_us.shape[0], f(s, k), dtype) for k, s in enumerate(streams)])

    t_us = np.concatenate([s.t_us for s in streams])
    order = np.argsort(t_us, kind="stable")
    cls = [_class(s.name) for s in streams]
    columns = (
        t_us,
        flat,
        start,
        each(lambda s, k: sizes[k], np.int64),
        each(lambda s, k: cls[k].id, np.int64),
        each(lambda s, k: cls[k].crc_extra, np.int64),
        each(lambda s, k: s.sysid << 8 | s.compid, np.int64),
    )
    ordered = [c if c is flat else c[order] for c in columns]
    data = _frame(*ordered, _CRC_TABLE)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part")
    tmp.write_bytes(data.tobytes())
    tmp.replace(path)
    return int(t_us.shape[0])


def log_for(minutes: float, vehicles: int, keep: Path | None) -> Path:
    """The benchmark's log, made if it is not there yet."""
    path = (
        keep
        or Path(tempfile.gettempdir())
        / "quadlink-bench"
        / f"replay-v{GENERATOR_VERSION}-{minutes:g}min-{vehicles}veh.tlog"
    )
    if path.exists():
        print(f"log: {path} (kept from an earlier run)")
        return path
    t = time.perf_counter()
    n = generate(path, minutes, vehicles)
    print(
        f"log: {path}: {n} messages, {path.stat().st_size / 1e6:.1f} MB, "
        f"made in {time.perf_counter() - t:.1f} s"
    )
    return path


# --- the rows --------------------------------------------------------------------------


def mavlogdump_count(path: Path) -> int:
    """Run mavlogdump.py on the log, one line per message; the number of lines it printed."""
    spec = importlib.util.find_spec("pymavlink.tools.mavlogdump")
    assert spec is not None and spec.origin is not None, "pymavlink's tools are not installed"
    cmd = [sys.executable, spec.origin, "--no-bad-data", str(path)]
    lines = 0
    with subprocess.Popen(cmd, stdout=subprocess.PIPE) as proc:
        assert proc.stdout is not None
        while chunk := proc.stdout.read(1 << 20):
            lines += chunk.count(b"\n")
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}")
    return lines


def replay_command(path: Path) -> int:
    """``quadlink replay LOG --out DIR`` in a fresh process: read, rebuild, measure, draw, report."""
    with tempfile.TemporaryDirectory() as out:
        p = subprocess.run(
            [sys.executable, "-m", "quadlink", "replay", str(path), "--out", out, "--quiet"],
            capture_output=True,
            text=True,
            check=False,
        )
        if p.returncode != 0:
            raise SystemExit(f"quadlink replay failed: {p.stderr.strip()[-500:]}")
        doc = json.loads((Path(out) / "metrics.json").read_text())
        return int(doc["log"]["messages"])


def rows(path: Path) -> dict[str, Callable[[], int]]:
    """Each row of the table: its name and a call that reads the whole log, returning the
    number of messages it read."""
    return {
        "read_tlog, every type decoded": lambda: read_tlog(path).stats.records,
        "read_tlog, replay's types decoded": lambda: read_tlog(path, REPLAY_TYPES).stats.records,
        "quadlink replay: the log as a FlightLog": lambda: int(read_flight_tlog(path).stats["messages"]),
        "quadlink replay LOG (the whole command)": lambda: replay_command(path),
        BASELINE: lambda: mavlogdump_count(path),
    }


def best_of(fn: Callable[[], int], repeat: int) -> tuple[float, int]:
    best, count = float("inf"), 0
    for _ in range(repeat):
        t = time.perf_counter()
        count = fn()
        best = min(best, time.perf_counter() - t)
    return best, count


def first_call(path: Path) -> tuple[float, float]:
    """read_tlog's first call in a fresh process [s]: with numba's on-disk cache warm (this
    process has just filled it), and with an empty one (the compile a first install pays)."""
    code = (
        "import sys, time; t = time.perf_counter(); from quadlink.logs.tlog import read_tlog; "
        "read_tlog(sys.argv[1]); print(time.perf_counter() - t)"
    )
    out = []
    with tempfile.TemporaryDirectory() as empty:
        for env in ({}, {"NUMBA_CACHE_DIR": empty}):
            p = subprocess.run(
                [sys.executable, "-c", code, str(path)],
                env={**os.environ, **env},
                capture_output=True,
                text=True,
                check=True,
            )
            out.append(float(p.stdout.split()[-1]))
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="the log's length (default 30)")
    ap.add_argument("--vehicles", type=int, default=7, help="vehicles in the formation (default 7)")
    ap.add_argument("--keep", type=Path, default=None, help="make (or reuse) the log at this path")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each quadlink row, best kept (default 3)")
    ap.add_argument("--skip", action="append", default=[], help="leave out a row (by name; repeatable)")
    args = ap.parse_args()

    small = Path(tempfile.gettempdir()) / "quadlink-bench" / f"replay-v{GENERATOR_VERSION}-warmup.tlog"
    if not small.exists():
        generate(small, 0.05, 2)
    t = time.perf_counter()
    read_tlog(small)  # this process's compile or cache load, out of the figures below
    here = time.perf_counter() - t
    cached_s, cold_s = first_call(small)
    print(
        f"read_tlog's first call in a process (import included): {cold_s:.2f} s with numba's cache "
        f"empty (compiling), {cached_s:.2f} s with it warm; here {here:.2f} s"
    )

    path = log_for(args.minutes, args.vehicles, args.keep)
    mb = path.stat().st_size / 1e6
    results: dict[str, tuple[float, int]] = {}
    for name, fn in rows(path).items():
        if name in args.skip:
            continue
        results[name] = best_of(fn, 1 if name == BASELINE else args.repeat)
        print(f"  {name}: {results[name][0]:.2f} s", flush=True)

    base = results.get(BASELINE)
    w = max(len(n) for n in [*results, "tool"])
    print(f"\n{'tool':<{w}} {'seconds':>8} {'MB/s':>8} {'messages/s':>12} {'messages':>10} {'speed-up':>9}")
    for name, (s, n) in results.items():
        up = f"{(n / s) / (base[1] / base[0]):.1f}x" if base and base[1] else "-"
        print(f"{name:<{w}} {s:8.2f} {mb / s:8.1f} {n / s:12.0f} {n:10d} {up:>9}")
    counts = {n for _, n in results.values()}
    print(f"\nmessage counts {'agree' if len(counts) == 1 else 'DIFFER: ' + str(sorted(counts))}")


if __name__ == "__main__":
    main()
