"""Start and stop a fleet from Python (tests, ``quadlink fly``'s embedded simulator)."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from .config import FleetConfig
from .fleet import Fleet


def _free(kind: int, port: int, host: str) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_base_port(n: int, personality: str = "px4", host: str = "127.0.0.1") -> int:
    """A base port whose whole block of vehicle ports is free right now."""
    import random

    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - 10 * n - 4100)
        if personality == "ardupilot":
            ports = [(socket.SOCK_STREAM, base + 10 * i) for i in range(n)]
        else:
            ports = [(socket.SOCK_DGRAM, base + i) for i in range(n)]
            ports += [(socket.SOCK_DGRAM, base + max(40, n) + i) for i in range(n)]
            gcs = base + 10 if n <= 10 else base + 2 * max(40, n)  # FleetConfig.gcs_port
            ports += [(socket.SOCK_DGRAM, base + 4030 + i) for i in range(n)] + [(socket.SOCK_DGRAM, gcs)]
        if all(_free(kind, p, host) for kind, p in ports):
            return base
    raise RuntimeError("no free block of ports found")


@contextmanager
def running_fleet(cfg: FleetConfig) -> Iterator[Fleet]:
    """A fleet running in a background thread; stopped and its sockets closed on exit."""
    fleet = Fleet(cfg, log=lambda _s: None)
    stop = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            fleet.run(stop.is_set)
        except BaseException as exc:  # surfaced to the test on exit
            errors.append(exc)

    thread = threading.Thread(target=run, name="sitl-mock", daemon=True)
    try:
        thread.start()
        yield fleet
    finally:
        stop.set()
        thread.join(timeout=10.0)
        if thread.is_alive():  # closing sockets under a live loop would only add noise
            raise RuntimeError("sitl-mock fleet thread did not stop within 10 s")
        fleet.close()
    if errors:
        raise errors[0]
