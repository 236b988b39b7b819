"""The parts of a config that only ``quadlink fly`` reads: links, world frame, flight phases,
timeouts, failsafes, the embedded simulator and logging (the rest is ``quadlink.config.scenario``).

Keys, every one optional::

    flight:   {start: ground | takeoff, takeoff_altitude_m: 2.5, prediction: true,
               telemetry_hz: 50, timesync_hz: 5, yaw_rate_deg_s: 15,
               join: {speed_m_s: 1.0, accel_m_s2: 0.5, min_m: 0.1, min_m_s: 0.05}}
    world:    {frame: gps | offsets, origin: {lat_deg, lon_deg, alt_m}}  # default: the leader's home
    timeouts: {connect_s: 15, telemetry_s: 0.5, preflight_s: 30, disarm_s: 120}
    failsafe: {leader_lost: hold_then_land | hold | land, hold_s: 5, battery_min_pct: 20}
    sim:      embedded | none | {mode: embedded, personality: px4 | ardupilot, lockstep: true,
               speedup: 10, faults: "loss=0.1,delay=0.02", seed: 1, companion: rise,
               lockstep_timeout_s: 3.0, ready_after_s: 0, heading_deg: null}
    logging:  {dir: runs, signals: true, status_hz: 4}
    links:    {signing: {key_file: fleet.key}}  # MAVLink 2 signing key of every link
              # (a vehicle's own: vehicles[].signing_key_file); relative to the config's folder
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

from quadlink.config.node import Node, show
from quadlink.errors import QuadlinkError
from quadlink.mavlink.urls import url_problem as url_problem  # the link's own check

MAX_STREAM_HZ = 250.0  # the fastest telemetry PX4, ArduPilot and sitl_mock stream on request
MAX_WAIT_S = 3600.0  # any timeout or hold: longer is a typo, and a wait that long looks like a hang


@dataclass(frozen=True)
class SimConfig:
    """``sim: embedded``: quadlink fly starts a sitl_mock fleet for the config's vehicles."""

    personality: str = "px4"
    lockstep: bool = True
    speedup: float = 10.0  # pace while nobody answers in lockstep (preflight, landing)
    faults: str = ""  # sitl_mock's --faults syntax
    seed: int = 1
    companion: str = "rise"
    lockstep_timeout_s: float = 3.0  # generous: a busy machine must not break the lockstep
    noise_position_m: float = 0.0
    noise_attitude_rad: float = 0.0
    onboard_log: bool = False  # each vehicle also writes its own log (PX4 .ulg / ArduPilot .bin)
    ready_after_s: float = 0.0  # the vehicles' estimate is valid after this (SITL: PX4 5 s, ArduPilot 38 s)
    heading_deg: float | None = None  # compass heading they boot with; None: the reference's yaw


@dataclass(frozen=True)
class FlightConfig:
    start: str = "ground"  # ground (the paper's take-off) | takeoff (autopilot take-off first)
    takeoff_altitude_m: float = 2.5
    prediction: bool = True
    telemetry_hz: float | None = None  # None: the outer-loop rate
    timesync_hz: float = 5.0
    yaw_rate_deg_s: float = 15.0  # the most the mission's heading turns to a configured yaw
    join_speed_m_s: float = 1.0  # a vehicle's path from where it starts to its place: peak speed
    join_accel_m_s2: float = 0.5  # ... and acceleration
    join_min_m: float = 0.1  # closer than this, and ...
    join_min_m_s: float = 0.05  # ... slower than this against where it should be: it starts in place
    world_frame: str = "gps"  # gps | offsets
    gps_origin: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
    connect_timeout_s: float = 15.0
    telemetry_timeout_s: float = 0.5
    preflight_timeout_s: float = 30.0
    disarm_timeout_s: float = 120.0
    leader_lost: str = "hold_then_land"
    hold_s: float = 5.0
    battery_min_pct: float = 20.0
    sim: SimConfig | None = None
    signing_key_file: str | None = None  # links.signing.key_file, resolved against the config's folder
    log_dir: str = "runs"
    signals: bool = True
    status_hz: float = 4.0


def read_flight(root: Node) -> FlightConfig:
    """Read the fly-only sections of a config (see the module's docstring)."""
    f = root.child("flight")
    start = f.choice("start", "ground", ("ground", "takeoff"))
    takeoff_alt = f.number("takeoff_altitude_m", 2.5, positive=True, maximum=1000.0)
    prediction = f.boolean("prediction", True)
    telemetry_hz = f.number("telemetry_hz", None, optional=True, positive=True)
    if telemetry_hz == telemetry_hz and telemetry_hz > MAX_STREAM_HZ:
        f.fail(f.key("telemetry_hz"), f"expected at most {MAX_STREAM_HZ:g} Hz, got {telemetry_hz:g}")
    timesync_hz = f.number("timesync_hz", 5.0, positive=True, maximum=MAX_STREAM_HZ)
    yaw_rate = f.number("yaw_rate_deg_s", 15.0, positive=True, maximum=3600.0)
    j = f.child("join")
    join = (
        j.number("speed_m_s", 1.0, positive=True, maximum=100.0),
        j.number("accel_m_s2", 0.5, positive=True, maximum=100.0),
        j.number("min_m", 0.1, minimum=0.0),
        j.number("min_m_s", 0.05, minimum=0.0),
    )
    j.finish()
    f.finish()
    w = root.child("world")
    frame = w.choice("frame", "gps", ("gps", "offsets"))
    origin = None
    if w.has("origin"):
        o = w.child("origin")
        lat = o.number("lat_deg")
        lon = o.number("lon_deg")
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            o.fail(o.path, f"expected latitude in [-90, 90] and longitude in [-180, 180], got {lat}, {lon}")
        origin = (lat, lon, o.number("alt_m", 0.0, minimum=-12_000.0, maximum=100_000.0))
        o.finish()
    w.finish()
    t = root.child("timeouts")
    timeouts = (
        t.number("connect_s", 15.0, positive=True, maximum=MAX_WAIT_S),
        t.number("telemetry_s", 0.5, positive=True, maximum=MAX_WAIT_S),
        t.number("preflight_s", 30.0, positive=True, maximum=MAX_WAIT_S),
        t.number("disarm_s", 120.0, positive=True, maximum=MAX_WAIT_S),
    )
    t.finish()
    fs = root.child("failsafe")
    leader_lost = fs.choice("leader_lost", "hold_then_land", ("hold_then_land", "hold", "land"))
    hold_s = fs.number("hold_s", 5.0, minimum=0.0, maximum=MAX_WAIT_S)
    battery = fs.number("battery_min_pct", 20.0, minimum=0.0, maximum=100.0)
    fs.finish()
    lg = root.child("logging")
    log_dir = lg.string("dir", "runs")
    signals = lg.boolean("signals", True)
    status_hz = lg.number("status_hz", 4.0, minimum=0.0, maximum=100.0)
    lg.finish()
    key_file = _links(root)
    return FlightConfig(
        start=start,
        takeoff_altitude_m=takeoff_alt,
        prediction=prediction,
        telemetry_hz=None if telemetry_hz != telemetry_hz else telemetry_hz,
        timesync_hz=timesync_hz,
        yaw_rate_deg_s=yaw_rate,
        join_speed_m_s=join[0],
        join_accel_m_s2=join[1],
        join_min_m=join[2],
        join_min_m_s=join[3],
        world_frame=frame,
        gps_origin=origin,
        connect_timeout_s=timeouts[0],
        telemetry_timeout_s=timeouts[1],
        preflight_timeout_s=timeouts[2],
        disarm_timeout_s=timeouts[3],
        leader_lost=leader_lost,
        hold_s=hold_s,
        battery_min_pct=battery,
        sim=_sim(root),
        signing_key_file=key_file,
        log_dir=log_dir,
        signals=signals,
        status_hz=status_hz,
    )


def _optional(x: float) -> float | None:
    return None if x != x else x


def _sim(root: Node) -> SimConfig | None:
    value = root.raw("sim", "none")
    if isinstance(value, str):
        if value not in ("embedded", "none"):
            root.fail("sim", f"expected embedded, none or a mapping with mode: embedded, got {show(value)}")
        return SimConfig() if value == "embedded" else None
    s = root.child("sim")
    mode = s.choice("mode", "embedded", ("embedded", "none"))
    cfg = SimConfig(
        personality=s.choice("personality", "px4", ("px4", "ardupilot")),
        lockstep=s.boolean("lockstep", True),
        speedup=s.number("speedup", 10.0, positive=True, maximum=1000.0),
        faults=s.raw("faults", "") or "",
        seed=s.integer("seed", 1, maximum=2**32 - 1),
        companion=s.choice("companion", "rise", ("rise", "stock")),
        lockstep_timeout_s=s.number("lockstep_timeout_s", 3.0, positive=True, maximum=MAX_WAIT_S),
        noise_position_m=s.number("noise_position_m", 0.0, minimum=0.0, maximum=100.0),
        noise_attitude_rad=s.number("noise_attitude_rad", 0.0, minimum=0.0, maximum=3.2),
        onboard_log=s.boolean("onboard_log", False),
        ready_after_s=s.number("ready_after_s", 0.0, minimum=0.0, maximum=MAX_WAIT_S),
        heading_deg=_optional(s.number("heading_deg", None, optional=True)),
    )
    if not isinstance(cfg.faults, str) or len(cfg.faults) > 1000 or not cfg.faults.isprintable():
        s.fail(
            s.key("faults"), f"expected a fault spec such as 'loss=0.1,delay=0.02', got {show(cfg.faults)}"
        )
    s.finish()
    return cfg if mode == "embedded" else None


KEY_FILE_MAX_BYTES = 4096  # a key file is 64 hex digits and a newline
KEY_HEX_DIGITS = 64
KEY_HINT = (
    '64 hexadecimal digits (a 32-byte MAVLink 2 signing key, e.g. from python -c "import secrets; '
    'print(secrets.token_hex(32))")'
)


def _links(root: Node) -> str | None:
    links = root.child("links")
    sg = links.child("signing")
    if "key" in sg.data or "secret_key" in sg.data:
        bad = "key" if "key" in sg.data else "secret_key"
        sg.fail(sg.key(bad), "not the key itself in the config: put it in a file and give key_file: PATH")
    path = key_file_path(sg, "key_file") if sg.has("key_file") else None
    sg.finish()
    links.finish()
    return path


def key_file_path(node: Node, name: str) -> str:
    """A key file's path as given (text), resolved against the config file's folder."""
    text = node.string(name, max_len=1000)
    path = Path(os.path.expanduser(text))
    if not path.is_absolute():
        # "<config>": a mapping that came from no file: relative to the working folder
        base = Path() if node.source.startswith("<") or not node.source else Path(node.source).parent
        path = base / path
    return str(path)


def read_key_file(source: str, key: str, path: str) -> tuple[bytes, str | None]:
    """(the key, a warning or None) of the key file at path; a QuadlinkError naming the config
    file, its key and what was expected otherwise. The file's text never goes into a message."""
    where = f"{source}: {key}: {path}"
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise QuadlinkError(f"{where}: cannot read the key file: not a regular file; expected {KEY_HINT}")
        with open(path, "rb") as f:
            raw = f.read(KEY_FILE_MAX_BYTES + 1)
    except OSError as exc:
        raise QuadlinkError(
            f"{where}: cannot read the key file: {exc.strerror or exc}; expected a file of {KEY_HINT}"
        ) from None
    try:
        digits = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        digits = None
    got = _key_text_problem(raw, digits)
    if got is not None:
        raise QuadlinkError(f"{where}: expected {KEY_HINT} and nothing else, got {got}")
    assert digits is not None
    warning = None
    if info.st_mode & 0o077:
        warning = (
            f"{where}: warning: the signing key file is readable by others (mode "
            f"{stat.S_IMODE(info.st_mode):04o}): chmod 600 it"
        )
    return bytes.fromhex(digits), warning


def _key_text_problem(raw: bytes, digits: str | None) -> str | None:
    """What a key file holds instead of a key (never the text itself), or None."""
    if len(raw) > KEY_FILE_MAX_BYTES:
        return f"more than {KEY_FILE_MAX_BYTES} bytes"
    if digits is None:
        return "bytes that are not ASCII text"
    if not digits:
        return "an empty file"
    if len(digits) != KEY_HEX_DIGITS:
        return f"{len(digits)} characters"
    if any(c not in "0123456789abcdefABCDEF" for c in digits):
        return "64 characters that are not all hexadecimal digits"
    return None
