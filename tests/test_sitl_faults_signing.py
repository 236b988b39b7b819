"""Faults on purpose and MAVLink 2 signing."""

import socket
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from sitl_client import Client

from sitl_mock.config import FleetConfig
from sitl_mock.faults import Faults, FaultSpecError, FaultyPipe, parse_spec
from sitl_mock.harness import free_base_port, running_fleet

KEY = bytes(range(32))


def _pipe(**kw: object) -> FaultyPipe:
    return FaultyPipe(Faults(**kw), np.random.default_rng(7))  # type: ignore[arg-type]


def _through(p: FaultyPipe, n: int = 5000, dt: float = 0.001) -> list[tuple[float, bytes]]:
    out = []
    for k in range(n):
        p.push(k * dt, k.to_bytes(4, "big") * 4)
        out += [(k * dt, b) for b in p.pop_due(k * dt)]
    out += [(n * dt + 100, b) for b in p.pop_due(n * dt + 100)]
    return out


def test_loss() -> None:
    assert len(_through(_pipe(loss=0.2))) == pytest.approx(4000, rel=0.05)


def test_delay_is_exact_in_simulated_time() -> None:
    got = _through(_pipe(delay=0.05))
    sent = {b: int.from_bytes(b[:4], "big") * 0.001 for _, b in got}
    assert all(t - sent[b] == pytest.approx(0.05, abs=1e-9) for t, b in got if t < 5)


def test_jitter_stays_in_its_band() -> None:
    got = _through(_pipe(delay=0.02, jitter=0.01))
    lags = [t - int.from_bytes(b[:4], "big") * 0.001 for t, b in got if t < 5]
    assert min(lags) >= 0.01 - 1e-3 and max(lags) <= 0.03 + 1e-3
    assert np.std(lags) > 0.003


def test_duplication_and_reordering() -> None:
    assert len(_through(_pipe(dup=0.1))) == pytest.approx(5500, rel=0.03)
    order = [int.from_bytes(b[:4], "big") for _, b in _through(_pipe(delay=0.01, reorder=0.1))]
    assert sorted(order) == list(range(5000)) and order != sorted(order)


def test_corruption_flips_one_bit() -> None:
    got = [b for _, b in _through(_pipe(corrupt=0.05))]
    bad = [b for b in got if b != b[:4] * 4]
    assert len(bad) == pytest.approx(250, rel=0.25)
    for b in bad:
        chunks = [b[k : k + 4] for k in range(0, 16, 4)]
        ref = max(set(chunks), key=chunks.count) * 4  # three of the four copies are intact
        assert sum(bin(x ^ y).count("1") for x, y in zip(b, ref, strict=True)) == 1


def test_cut_window_drops_everything_inside() -> None:
    got = _through(_pipe(cuts=((1.0, 2.0),)))
    sent = [int.from_bytes(b[:4], "big") * 0.001 for _, b in got]
    assert not any(1.0 <= t < 2.0 for t in sent)
    assert len(got) == 4000


def test_spec_syntax() -> None:
    per = parse_spec("loss=0.1,up.delay=0.02;@1:cut=10-15,down.jitter=0.005", 3)
    assert per[0][0] == Faults(loss=0.1, delay=0.02) and per[0][1] == Faults(loss=0.1)
    assert per[1][0].cuts == ((10.0, 15.0),) and per[1][1].jitter == 0.005
    for bad in ("loss=2", "delay=-1", "cut=5-3", "speed=3", "@7:loss=0.1", "loss"):
        with pytest.raises(FaultSpecError):
            parse_spec(bad, 3)


def test_uplink_cut_and_downlink_delay_over_udp() -> None:
    base = free_base_port(1)
    spec = parse_spec("up.cut=2-3;down.delay=0.5", 1)
    with running_fleet(FleetConfig(n=1, base_port=base, speedup=4.0, faults=spec, ready_after_s=0.0)):
        c = Client(f"udpin:127.0.0.1:{base}")
        stamps: list[int] = []
        give_up = time.monotonic() + 60.0  # only stops a hung test; the wait is on simulated time
        while (not stamps or stamps[-1] < 4000) and time.monotonic() < give_up:
            m = c.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.1)
            if m is not None:
                stamps.append(m.time_boot_ms)
        assert stamps and stamps[-1] >= 4000
        assert any(s < 2000 for s in stamps) and any(s >= 3000 for s in stamps)
        assert not any(2000 <= s < 3000 for s in stamps)
        c.pump(0.1)
        sent_at = c.latest["LOCAL_POSITION_NED"].time_boot_ms / 1000.0
        c.conn.mav.timesync_send(0, 12345)
        reply = c.wait("TIMESYNC", lambda m: m.ts1 == 12345)
        assert reply.tc1 / 1e9 >= sent_at + 0.5
        c.close()


def _until(cond: Callable[[], bool], give_up_s: float = 30.0) -> None:
    """Wait for an event (a counter the fleet moves); the wall-clock bound only stops a hung test."""
    end = time.monotonic() + give_up_s
    while not cond():
        assert time.monotonic() < end, "the event never came"
        time.sleep(0.005)


def test_signing_signs_and_rejects_unsigned_wrong_and_replayed() -> None:
    base = free_base_port(1)
    with running_fleet(
        FleetConfig(n=1, base_port=base, speedup=2.0, signing_key=KEY, ready_after_s=0.0)
    ) as fleet:
        good = Client(f"udpin:127.0.0.1:{base}")
        good.conn.setup_signing(KEY, sign_outgoing=True)
        hb = good.wait("HEARTBEAT")
        assert hb._signed  # the vehicle signs what it sends
        vehicle_port = fleet.links[0].links[0].local[1]
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def send_arm(key: bytes | None, ts: int | None = None) -> bytes:
            enc = mav.MAVLink(None, srcSystem=200, srcComponent=1)
            if key is not None:
                enc.signing.secret_key = key
                enc.signing.sign_outgoing = True
                enc.signing.link_id = 3
                enc.signing.timestamp = ts or int((time.time() - 1420070400) * 1e5)
            data = enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc)
            raw.sendto(data, ("127.0.0.1", vehicle_port))
            return bytes(data)

        counters = fleet.links[0].counters
        before = counters.received
        send_arm(None)  # unsigned
        send_arm(bytes(32))  # wrong key
        # The vehicle has judged both when it has counted them: nothing of theirs was handled.
        _until(lambda: counters.refused.get("unsigned", 0) + counters.refused.get("bad signature", 0) >= 2)
        assert fleet.autopilots[0].armed is False
        assert counters.received == before
        packet = send_arm(KEY)
        good.wait("HEARTBEAT", lambda m: m.base_mode & 128)  # signed with the key: accepted
        assert good.command(400, 0) == 0  # disarm, from the properly signed client
        raw.sendto(packet, ("127.0.0.1", vehicle_port))  # the old signed arm, replayed
        _until(lambda: counters.refused.get("replayed", 0) >= 1)
        assert fleet.autopilots[0].armed is False
        raw.close()
        good.close()
