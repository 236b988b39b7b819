"""The bounds on what a config may ask for: each value that sets how much is computed or kept,
and the memory a run would keep (refused before it starts)."""

from __future__ import annotations

from quadlink.errors import QuadlinkError

MAX_DURATION_S = 86_400.0  # a day
MAX_OUTER_HZ = 1_000.0  # DESIGN.md s6: the outer loops gain nothing above 1 kHz
MAX_PLANT_HZ = 20_000.0  # ten times the rate the attitude RISE needs
MAX_FOLLOWERS = 254  # with the leader, every MAVLink system id 1-255
MAX_WAYPOINTS = 10_000
MAX_EVENTS = 1_000  # disturbance pulses
MAX_WAIT_S = 3600.0  # any timeout or hold: longer is a typo, and a wait that long looks like a hang
# What a run keeps in memory grows with vehicles x duration x rate: sim about 48 bytes per
# vehicle and outer tick (the reference and slot tables) plus 256 per vehicle and record
# (the states), fly about 500 per vehicle and tick (its tracks). A run that would keep more
# than MAX_RUN_BYTES is refused before it starts (7 vehicles: sim at 1 kHz about 80 minutes,
# fly at 50 Hz about 6 hours).
MAX_RUN_BYTES = 4e9
SIM_TICK_BYTES, SIM_RECORD_BYTES, FLY_TICK_BYTES = 48.0, 256.0, 500.0


def is_time(x: object) -> bool:
    """Whether x is a time a mission can have [s]."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and 0.0 <= x <= MAX_DURATION_S


def sim_bytes_per_s(outer_hz: float, record_hz: float, n_vehicles: int) -> float:
    """What ``quadlink sim`` keeps per simulated second."""
    # at least 10 Hz: the pre-flight check samples the mission at 10 Hz
    ticks = max(outer_hz, 10.0) * SIM_TICK_BYTES
    return n_vehicles * (ticks + min(record_hz, outer_hz) * SIM_RECORD_BYTES)


def fly_bytes_per_s(telemetry_hz: float, n_vehicles: int) -> float:
    """What ``quadlink fly`` keeps per second of flight."""
    return n_vehicles * telemetry_hz * FLY_TICK_BYTES


def check_size(source: str, key: str, duration_s: float, bytes_per_s: float, what: str = "the run") -> None:
    """Refuse a run that would keep more than MAX_RUN_BYTES in memory (key: what to name in
    the message, ``duration_s`` or a command-line option)."""
    if duration_s * bytes_per_s > MAX_RUN_BYTES:
        raise QuadlinkError(
            f"{source}: {key}: expected at most {MAX_RUN_BYTES / bytes_per_s:.0f} s for these vehicles and "
            f"rates ({what} would keep about {duration_s * bytes_per_s / 1e9:.1f} GB in memory, at most "
            f"{MAX_RUN_BYTES / 1e9:g} GB), got {duration_s:g}"
        )
