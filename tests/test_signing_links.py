"""Signing over real sockets: a sitl_mock fleet that signs, quadlink's Link on both of its
receive paths (whole datagrams decoded packet by packet, and pymavlink's byte parser), and the
vehicle's own receive path; forged, replayed and unsigned packets sent by raw UDP sockets."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from sitl_client import Client

from quadlink.mavlink import signing
from quadlink.mavlink.link import Link
from sitl_mock.config import FleetConfig
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port, running_fleet

KEY = bytes(range(32))
OTHER = bytes(32)
HOUR = 3600 * signing.UNITS_PER_S


def forged(sysid: int, compid: int, link_id: int, ts: int, key: bytes = OTHER, **kw: Any) -> bytes:
    """A HEARTBEAT on a given stream, signed with another key (a forger's)."""
    enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.signing.secret_key, enc.signing.sign_outgoing = key, True
    enc.signing.link_id, enc.signing.timestamp = link_id, ts
    return bytes(enc.heartbeat_encode(2, 12, 0, 0, 3).pack(enc))


@pytest.fixture
def fleet() -> Iterator[tuple[Fleet, int]]:
    base = free_base_port(1)
    with running_fleet(
        FleetConfig(n=1, base_port=base, speedup=4.0, signing_key=KEY, ready_after_s=0.0)
    ) as f:
        yield f, base


def newest_stamp(link: Link, after_ms: int, give_up_s: float = 30.0) -> list[Any]:
    """Everything the link passes on until a LOCAL_POSITION_NED stamped after after_ms (the
    vehicle's own clock); the wall-clock bound only stops a hung test."""
    out: list[Any] = []
    end = time.monotonic() + give_up_s
    while time.monotonic() < end:
        got = link.recv()
        out += got
        if any(m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > after_ms for m in got):
            return out
        time.sleep(0.005)
    raise AssertionError(f"no LOCAL_POSITION_NED after {after_ms} ms")


def _stamp(msgs: list[Any]) -> int:
    return max(m.time_boot_ms for m in msgs if m.get_type() == "LOCAL_POSITION_NED")


@pytest.mark.parametrize("trailer", [b"", b"\x00"], ids=["datagram path", "byte parser"])
def test_a_forged_future_packet_does_not_lock_quadlink_out(fleet: tuple[Fleet, int], trailer: bytes) -> None:
    """A forged packet on the vehicle's own stream (sysid 1, component 1, link id 1) an hour
    ahead: refused and counted, and the genuine stream that follows still passes. A byte
    after the packet sends the datagram through pymavlink's parser instead."""
    _, base = fleet
    link = Link(f"udpin:127.0.0.1:{base}", signing_key=KEY)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        t0 = _stamp(newest_stamp(link, 0))
        future = signing.wall_clock() + HOUR
        for k in range(3):
            raw.sendto(forged(1, 1, 1, future + k) + trailer, ("127.0.0.1", base))
        _until(lambda: (link.recv(), link.refused.get(signing.BAD_SIGNATURE, 0))[1] >= 3)
        after = newest_stamp(link, t0 + 1000)  # a simulated second later: still heard
        assert {m.get_srcSystem() for m in after} == {1}
        assert any(m.get_type() == "HEARTBEAT" for m in newest_stamp(link, _stamp(after) + 1500))
        assert link.refused == {signing.BAD_SIGNATURE: 3}
    finally:
        raw.close()
        link.close()


def test_a_replayed_vehicle_packet_is_refused_and_counted(fleet: tuple[Fleet, int]) -> None:
    """The vehicle's packets captured on its ground-station link (the same bytes go out on both
    of its links) and sent again to quadlink's: refused as replays, counted in the session."""
    from quadlink.mavlink.session import Session

    f, base = fleet
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", f.cfg.gcs_port()))
    gcs.settimeout(10.0)
    link = Link(f"udpin:127.0.0.1:{base}", signing_key=KEY)
    session = Session("leader", link)
    try:
        captured = gcs.recv(65535)
        assert signing.is_signed(captured)
        for m in newest_stamp(link, 0):  # the genuine copies have arrived by now
            session.handle(m)
        link.recv()
        for _ in range(5):
            link.conn.port.sendto(captured, ("127.0.0.1", base))  # looped to our own socket
        _until(lambda: (link.recv(), link.refused.get(signing.REPLAYED, 0))[1] >= 5)
        assert session.refused == {"signing: replayed": 5}
        assert any("replay" in a for a in session.alerts)
    finally:
        gcs.close()
        link.close()


def test_a_forged_future_packet_does_not_lock_the_vehicle_out(fleet: tuple[Fleet, int]) -> None:
    """The same attack on sitl_mock's receive path: a forged command an hour ahead on the
    client's own stream, then the client's genuine commands: answered."""
    f, base = fleet
    client = Client(f"udpin:127.0.0.1:{base}")
    client.conn.setup_signing(KEY, sign_outgoing=True, link_id=4)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.wait("HEARTBEAT")
        vehicle_port = f.links[0].links[0].local[1]
        counters = f.links[0].counters
        enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)  # the client's ids
        enc.signing.secret_key, enc.signing.sign_outgoing = OTHER, True
        enc.signing.link_id, enc.signing.timestamp = 4, signing.wall_clock() + HOUR
        raw.sendto(
            enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc), ("127.0.0.1", vehicle_port)
        )
        _until(lambda: counters.refused.get("bad signature", 0) >= 1)
        assert f.autopilots[0].armed is False
        assert client.arm() == mav.MAV_RESULT_ACCEPTED  # the genuine stream goes on
        assert client.arm(False) == mav.MAV_RESULT_ACCEPTED
        assert counters.refused == {"bad signature": 1}
    finally:
        raw.close()
        client.close()


def _until(cond: Callable[[], Any], give_up_s: float = 30.0) -> None:
    end = time.monotonic() + give_up_s
    while not cond():
        assert time.monotonic() < end, "the event never came"
        time.sleep(0.005)
