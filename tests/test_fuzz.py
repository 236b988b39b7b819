"""The boundary, fuzzed: 100,000 random and mutated frames into a running ``quadlink fly``
flight, half into quadlink's receive path (a second sender on each vehicle's UDP link: the
datagram fast path and pymavlink's parser), half into sitl_mock's (each vehicle's own port).
The flight goes on and completes, nothing crashes, no setpoint quadlink sent is bad, and what
was refused is counted on both sides. The 1,000,000-frame run is ``benchmarks/bench_fuzz.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from flyhelp import formation_config
from fuzzframes import CHECKED_FROM_GCS, CHECKED_FROM_VEHICLE, FrameFuzzer, check_setpoints, fuzz_flight
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.mavlink.link import Link
from sitl_mock.harness import free_base_port

FRAMES = 100_000
MAX_TILT_DEG = 45.0  # configs/formation.yaml


def _decode_all(frames: list[bytes]) -> list[object]:
    dec = mav.MAVLink(None)
    dec.robust_parsing = True
    out: list[object] = []
    for f in frames:
        dec.buf, dec.buf_index, dec.expected_length = bytearray(), 0, mav.HEADER_LEN_V1 + 2
        out += dec.parse_buffer(f) or []
    return out


def _non_finite(m: object) -> bool:
    return any(isinstance(v, float) and not math.isfinite(v) for v in (getattr(m, n) for n in m.fieldnames))  # type: ignore[attr-defined]


@pytest.mark.parametrize("towards", ["quadlink", "vehicle"])
def test_the_generator_gets_frames_past_the_crc_to_the_decode_checks(towards: str) -> None:
    """Without this the fuzz could be all noise that no CRC lets through: valid frames with
    NaN fields, from the vehicle's own system (towards quadlink) or addressed to the vehicle
    (towards it), must come out of pymavlink's parser decoded."""
    fz = FrameFuzzer(seed=3, n_vehicles=7)
    fz.stamp_ms = 123_456
    frames = [fz.frame(towards, 2) for _ in range(5000)]
    msgs = _decode_all(frames)
    kinds = CHECKED_FROM_VEHICLE if towards == "quadlink" else CHECKED_FROM_GCS
    bad = [m for m in msgs if m.get_type() == "BAD_DATA"]  # type: ignore[attr-defined]
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]  # type: ignore[attr-defined]
    assert len(bad) > 1000 and len(good) > 1000
    if towards == "quadlink":
        own = [m for m in good if m.get_srcSystem() == 2 and m.get_type() in kinds]  # type: ignore[attr-defined]
        assert all(m.get_srcComponent() != 1 for m in own)  # type: ignore[attr-defined]
    else:
        own = [m for m in good if getattr(m, "target_system", None) == 2 and m.get_type() in kinds]
    nan = [m for m in own if _non_finite(m)]
    assert len(nan) > 300, "too few valid frames with non-finite values reach the decode checks"
    assert {m.get_type() for m in nan} >= set(kinds) - {"HOME_POSITION", "GLOBAL_POSITION_INT"}  # type: ignore[attr-defined]
    # Stamped frames carry the vehicle's time, so the stamp checks do not drop them first.
    stamped = [m for m in own if hasattr(m, "time_boot_ms")]
    assert stamped and all(abs(m.time_boot_ms - 123_456) < 100 for m in stamped)  # type: ignore[attr-defined]
    # Every mutation was drawn, and the run is the seed's.
    assert all(n > 300 for n in fz.counts.values()) and len(fz.counts) == 10
    again = FrameFuzzer(seed=3, n_vehicles=7)
    again.stamp_ms = 123_456
    assert [again.frame(towards, 2) for _ in range(5000)] == frames


def test_quadlink_link_counts_what_it_cannot_decode_on_both_paths() -> None:
    """The frames reach quadlink's Link.recv over a real socket: whole valid datagrams go the
    fast path, the rest pymavlink's parser; noise is counted in ``bad``, never raised."""
    import socket

    port = free_base_port(1)
    link = Link(f"udpin:127.0.0.1:{port}")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fz = FrameFuzzer(seed=4, n_vehicles=1)
        got = []
        for _ in range(20):
            for _ in range(100):
                tx.sendto(fz.frame("quadlink", 1), ("127.0.0.1", port))
            import select

            while select.select([link.fileno()], [], [], 0.5)[0]:
                batch = link.recv()
                if not batch:
                    break
                got += batch
        assert link.bad > 200 and link.received == len(got) > 200
        assert any(_non_finite(m) for m in got)  # the decode checks' business, not the link's
    finally:
        tx.close()
        link.close()


def test_a_flight_fuzzed_with_100k_frames_completes(tmp_path: Path) -> None:
    cfg = formation_config(tmp_path, "fuzz")
    # 12 s of mission, the fuzz over its first 8 simulated seconds.
    r = fuzz_flight(
        cfg,
        tmp_path / "run",
        frames=FRAMES,
        seed=11,
        fuzz_sim_s=8.0,
        n_vehicles=7,
        max_tilt_deg=MAX_TILT_DEG,
        duration_s=12.0,
    )
    m = r.metrics
    assert not r.tracebacks, r.stderr_tail
    assert sum(r.sent.values()) == FRAMES, f"only {r.sent} sent over {r.fuzz_sim_s:.1f} s simulated"
    assert m.get("completed") is True, r.stderr_tail
    assert m["vehicles_lost"] == [], m["verdict"]
    # The exit status is the verdict's: 0 with nothing failing, 1 with the reason named.
    assert r.exit_code == (0 if not m["verdict"] and not m["diverged"] else 1), (r.exit_code, m["verdict"])
    assert r.exit_code == 0, m["verdict"]
    assert r.setpoints > 7 * 50 * 8 and r.bad_setpoints == []
    # What was refused, counted on both sides.
    refused = {what for v in m["refused"].values() for what in v}
    # the fuzz's frames on the vehicles' own system come from other components: not believed
    assert "telemetry from another component" in refused, refused
    assert sum(v["bad"] for v in m["links"].values()) > 5_000
    c = r.sitl_counters
    assert len(c) == 7, "sitl_mock did not report its counters"
    assert sum(v["bad_data"] for v in c.values()) > 5_000
    assert sum(v["nonsense"] for v in c.values()) > 500 and sum(v["not_for_us"] for v in c.values()) > 1000


def test_the_setpoint_check_can_fail(tmp_path: Path) -> None:
    """check_setpoints reads quadlink's own SET_ATTITUDE_TARGET from a log and finds a bad one."""
    from quadlink.logs.tlog_writer import TlogWriter

    enc = mav.MAVLink(None, srcSystem=255, srcComponent=191)
    w = TlogWriter(tmp_path / "x.tlog")
    tilt = math.radians(60.0)
    w.write(bytes(enc.set_attitude_target_encode(1, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(enc)))
    w.write(
        bytes(
            enc.set_attitude_target_encode(
                2, 1, 1, 7, [math.cos(tilt / 2), math.sin(tilt / 2), 0, 0], 0, 0, 0, 1.2
            ).pack(enc)
        )
    )
    w.close()
    count, problems = check_setpoints(tmp_path / "x.tlog", MAX_TILT_DEG)
    assert count == 2 and any("tilt 60.00" in p for p in problems) and any("thrust" in p for p in problems)
