"""What ``quadlink fly`` needs of a loaded scenario beyond what ``quadlink sim`` does: the
controller and vehicle model it flies, rates its links can carry, a run that fits in memory,
one link per vehicle, and what its world frame and the embedded fleet need of each vehicle."""

from __future__ import annotations

from typing import TYPE_CHECKING

from quadlink.config.bounds import check_size, fly_bytes_per_s
from quadlink.config.embedded import SITL_MOCK_TICK_HZ
from quadlink.config.flight import MAX_STREAM_HZ
from quadlink.errors import QuadlinkError

if TYPE_CHECKING:
    from quadlink.config.scenario import Scenario


def check_flyable(s: Scenario) -> None:
    """What ``quadlink fly`` needs beyond what ``quadlink sim`` does; raises QuadlinkError."""
    src = s.source
    if s.controller != "rise":
        raise QuadlinkError(f"{src}: controller: expected rise when flown (the PD baseline is sim-only)")
    if s.followers_model != "quadrotor":
        raise QuadlinkError(f"{src}: followers_model: expected quadrotor when flown, got {s.followers_model}")
    hz = s.flight.telemetry_hz or s.rates.outer_hz
    if s.rates.outer_hz > MAX_STREAM_HZ:
        raise QuadlinkError(
            f"{src}: rates.outer_hz: expected at most {MAX_STREAM_HZ:g} Hz when flown (setpoints follow "
            f"telemetry, which autopilots stream at {MAX_STREAM_HZ:g} Hz at most), got {s.rates.outer_hz:g}"
        )
    if hz < s.rates.outer_hz:
        raise QuadlinkError(
            f"{src}: flight.telemetry_hz: expected at least rates.outer_hz ({s.rates.outer_hz:g}), got {hz:g}"
        )
    if s.disturbances.recalibrated:
        raise QuadlinkError(
            f"{src}: disturbances.recalibrated: applies to quadlink sim and sweep only; a flown vehicle "
            "is recalibrated by its hover throttle (vehicles[].hover_throttle)"
        )
    check_size(src, "duration_s", s.duration_s, fly_bytes_per_s(hz, len(s.vehicles)), "the flight")
    _check_links(s)
    _check_vehicle_keys(s)
    check_embedded(s)


def _check_vehicle_keys(s: Scenario) -> None:
    """Each vehicle's url, signing key and origin, as the world frame and the fleet need."""
    src, sim = s.source, s.flight.sim
    for i, v in enumerate(s.vehicles):
        if sim is None and v.url is None:
            raise QuadlinkError(f"{src}: vehicles[{i}].url: required (a pymavlink URL) unless sim: embedded")
        if sim is not None and v.url is not None:
            raise QuadlinkError(
                f"{src}: vehicles[{i}].url: not used with sim: embedded "
                "(the simulator's ports are chosen at run time)"
            )
        if sim is not None and v.signing_key_file is not None:
            raise QuadlinkError(
                f"{src}: vehicles[{i}].signing_key_file: not used with sim: embedded "
                "(the embedded fleet signs with links.signing.key_file)"
            )
        if s.flight.world_frame == "offsets" and sim is None and v.origin_enu_m is None:
            raise QuadlinkError(
                f"{src}: vehicles[{i}].origin_enu_m: required with world.frame: offsets "
                "(where the vehicle's local origin is in the world frame)"
            )


def _link_key(url: str) -> tuple[str, str, str]:
    """What two vehicles' links would share: a UDP port listened on (whatever the address:
    0.0.0.0 takes them all), a remote endpoint, or a device."""
    if url.startswith(("/dev/", "COM")) or url.startswith("serial:"):
        return ("device", "", url.removeprefix("serial:").split(",")[0])
    scheme, rest = url.split(":", 1)
    host, _, port = rest.rpartition(":")
    if scheme in ("udpin", "udp", "tcpin"):
        return (f"{scheme.removesuffix('in')} port", "", port)
    host = "127.0.0.1" if host in ("localhost", "0.0.0.0") else host
    return (scheme, host, port)


def _check_links(s: Scenario) -> None:
    """One link per vehicle: ``quadlink fly`` opens each vehicle's link itself, so two on one
    port would leave the second without traffic ("no HEARTBEAT")."""
    seen: dict[tuple[str, str, str], int] = {}
    for i, v in enumerate(s.vehicles):
        if v.url is None:
            continue
        key = _link_key(v.url)
        if key in seen:
            j = seen[key]
            other = s.vehicles[j]
            shared = v.sysid is not None and other.sysid is not None and v.sysid != other.sysid
            why = (
                "several autopilots on one shared link (distinct sysid) are not supported by quadlink fly "
                "yet: give each vehicle its own link (e.g. one output of a MAVLink router each)"
                if shared
                else "expected each vehicle on its own link"
            )
            raise QuadlinkError(
                f"{s.source}: vehicles[{i}].url: {v.url!r} is the link of vehicles[{j}] "
                f"({other.url!r}): {why}"
            )
        seen[key] = i


def check_embedded(s: Scenario) -> None:
    """What flying a config's vehicles in sitl_mock needs of its rates: the plant steps a
    whole number of times per telemetry tick, and in lockstep each outer tick is a whole
    number of telemetry ticks. Raises QuadlinkError."""
    sim = s.flight.sim
    if sim is None:
        return
    src, tick = s.source, SITL_MOCK_TICK_HZ
    ratio = s.rates.plant_hz / tick
    if s.rates.plant_hz < tick or abs(ratio - round(ratio)) > 1e-9:
        raise QuadlinkError(
            f"{src}: rates.plant_hz: expected a multiple of {tick:g} Hz (sitl_mock's telemetry tick), "
            f"got {s.rates.plant_hz:g}"
        )
    lock = tick / s.rates.outer_hz
    if sim.lockstep and abs(lock - round(lock)) > 1e-9:
        raise QuadlinkError(
            f"{src}: rates.outer_hz: expected a rate that divides {tick:g} Hz evenly in lockstep "
            f"(50, 125, 250), got {s.rates.outer_hz:g}"
        )
