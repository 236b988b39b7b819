"""The parts of a config that only ``quadlink fly`` reads: flight phases, world frame,
timeouts, failsafes, logging, links and the embedded simulator (the rest is
``quadlink.config.scenario``).

Keys, every one optional::

    flight:   {start: ground | takeoff, takeoff_altitude_m: 2.5, prediction: true,
               telemetry_hz: 50, timesync_hz: 5, yaw_rate_deg_s: 15,
               join: {speed_m_s: 1.0, accel_m_s2: 0.5, min_m: 0.1, min_m_s: 0.05}}
    world:    {frame: gps | offsets, origin: {lat_deg, lon_deg, alt_m}}  # default: the leader's home
    timeouts: {connect_s: 15, telemetry_s: 0.5, preflight_s: 30, disarm_s: 120}
    failsafe: {leader_lost: hold_then_land | hold | land, hold_s: 5, battery_min_pct: 20}
    sim:      embedded | none | {mode: embedded, ...}  # quadlink.config.embedded
    logging:  {dir: runs, signals: true, status_hz: 4}
    links:    {signing: {key_file: fleet.key}}  # MAVLink 2 signing key of every link
              # (a vehicle's own: vehicles[].signing_key_file); relative to the config's folder
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from quadlink.config.bounds import MAX_WAIT_S
from quadlink.config.embedded import SimConfig, read_sim
from quadlink.config.node import Node
from quadlink.config.signing import key_file_path, read_key_file
from quadlink.mavlink.urls import url_problem

__all__ = [
    "MAX_STREAM_HZ",
    "MAX_WAIT_S",
    "FlightConfig",
    "SimConfig",
    "key_file_path",
    "read_flight",
    "read_key_file",
    "url_problem",
]

MAX_STREAM_HZ = 250.0  # the fastest telemetry PX4, ArduPilot and sitl_mock stream on request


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
    """Read the fly-only sections of a config (see the module's docstring); each reader
    gives the FlightConfig fields of its section."""
    fields: dict[str, Any] = {}
    for read in (_flight, _world, _timeouts, _failsafe, _logging):
        fields.update(read(root))
    fields["signing_key_file"] = _links(root)
    fields["sim"] = read_sim(root)
    return FlightConfig(**fields)


def _flight(root: Node) -> dict[str, Any]:
    f = root.child("flight")
    fields: dict[str, Any] = {
        "start": f.choice("start", "ground", ("ground", "takeoff")),
        "takeoff_altitude_m": f.number("takeoff_altitude_m", 2.5, positive=True, maximum=1000.0),
        "prediction": f.boolean("prediction", True),
    }
    telemetry_hz = fields["telemetry_hz"] = f.optional_number("telemetry_hz", positive=True)
    if telemetry_hz is not None and telemetry_hz > MAX_STREAM_HZ:
        f.fail(f.key("telemetry_hz"), f"expected at most {MAX_STREAM_HZ:g} Hz, got {telemetry_hz:g}")
    fields["timesync_hz"] = f.number("timesync_hz", 5.0, positive=True, maximum=MAX_STREAM_HZ)
    fields["yaw_rate_deg_s"] = f.number("yaw_rate_deg_s", 15.0, positive=True, maximum=3600.0)
    j = f.child("join")
    fields["join_speed_m_s"] = j.number("speed_m_s", 1.0, positive=True, maximum=100.0)
    fields["join_accel_m_s2"] = j.number("accel_m_s2", 0.5, positive=True, maximum=100.0)
    fields["join_min_m"] = j.number("min_m", 0.1, minimum=0.0)
    fields["join_min_m_s"] = j.number("min_m_s", 0.05, minimum=0.0)
    j.finish()
    f.finish()
    return fields


def _world(root: Node) -> dict[str, Any]:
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
    return {"world_frame": frame, "gps_origin": origin}


def _timeouts(root: Node) -> dict[str, Any]:
    t = root.child("timeouts")
    fields: dict[str, Any] = {
        "connect_timeout_s": t.number("connect_s", 15.0, positive=True, maximum=MAX_WAIT_S),
        "telemetry_timeout_s": t.number("telemetry_s", 0.5, positive=True, maximum=MAX_WAIT_S),
        "preflight_timeout_s": t.number("preflight_s", 30.0, positive=True, maximum=MAX_WAIT_S),
        "disarm_timeout_s": t.number("disarm_s", 120.0, positive=True, maximum=MAX_WAIT_S),
    }
    t.finish()
    return fields


def _failsafe(root: Node) -> dict[str, Any]:
    fs = root.child("failsafe")
    fields: dict[str, Any] = {
        "leader_lost": fs.choice("leader_lost", "hold_then_land", ("hold_then_land", "hold", "land")),
        "hold_s": fs.number("hold_s", 5.0, minimum=0.0, maximum=MAX_WAIT_S),
        "battery_min_pct": fs.number("battery_min_pct", 20.0, minimum=0.0, maximum=100.0),
    }
    fs.finish()
    return fields


def _logging(root: Node) -> dict[str, Any]:
    lg = root.child("logging")
    fields: dict[str, Any] = {
        "log_dir": lg.string("dir", "runs"),
        "signals": lg.boolean("signals", True),
        "status_hz": lg.number("status_hz", 4.0, minimum=0.0, maximum=100.0),
    }
    lg.finish()
    return fields


def _links(root: Node) -> str | None:
    """``links.signing.key_file``, resolved; the key itself is refused."""
    links = root.child("links")
    sg = links.child("signing")
    why = "not the key itself in the config: put it in a file and give key_file: PATH"
    sg.refuse("key", why)
    sg.refuse("secret_key", why)
    path = key_file_path(sg, "key_file") if sg.has("key_file") else None
    sg.finish()
    links.finish()
    return path
