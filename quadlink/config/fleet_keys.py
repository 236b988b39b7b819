"""Every signing key a config names, read once: the fleet's (links.signing.key_file) and each
vehicle's own (vehicles[].signing_key_file)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from quadlink.config.scenario import Scenario
from quadlink.config.signing import read_key_file


@dataclass(frozen=True)
class SigningKeys:
    """Each vehicle's MAVLink 2 signing key (None: unsigned), read from the config's key files,
    and the warnings their reading gave. Its repr shows which vehicles sign, never a key."""

    by_vehicle: Mapping[str, bytes | None] = field(repr=False)
    fleet: bytes | None = field(default=None, repr=False)  # links.signing's (the embedded fleet's)
    warnings: tuple[str, ...] = ()

    def __repr__(self) -> str:
        signed = sorted(k for k, v in self.by_vehicle.items() if v is not None)
        return f"SigningKeys(signed={signed})"


def signing_keys(s: Scenario) -> SigningKeys:
    """Read every key file the config names (links.signing.key_file, vehicles[].signing_key_file);
    a QuadlinkError naming the config file and key for a file missing, unreadable or malformed."""
    cache: dict[str, tuple[bytes, str | None]] = {}
    warnings: list[str] = []

    def read(key: str, path: str) -> bytes:
        if path not in cache:
            cache[path] = read_key_file(s.source, key, path)
            if cache[path][1] is not None:
                warnings.append(cache[path][1])  # type: ignore[arg-type]
        return cache[path][0]

    fleet_path = s.flight.signing_key_file
    fleet = read("links.signing.key_file", fleet_path) if fleet_path is not None else None
    by_vehicle: dict[str, bytes | None] = {}
    for i, v in enumerate(s.vehicles):
        own = v.signing_key_file
        by_vehicle[v.name] = read(f"vehicles[{i}].signing_key_file", own) if own is not None else fleet
    return SigningKeys(by_vehicle, fleet, tuple(warnings))
