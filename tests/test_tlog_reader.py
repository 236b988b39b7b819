"""quadlink.logs.tlog and .playback on real logs: made in tmp_path with pymavlink's own
encoder (MAVLink 2 plain and signed, MAVLink 1) and quadlink's TlogWriter, read back against
pymavlink's decoding and counting; damaged in each way a log gets damaged; and played onto a
real UDP socket."""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlink.errors import QuadlinkError
from quadlink.logs.tlog import Tlog, looks_like_tlog, read_tlog
from quadlink.logs.tlog_writer import TlogWriter
from quadlink.replay import playback

# pymavlink after quadlink.mavlink, which puts it in MAVLink 2 (MAVLINK20)
from pymavlink import mavutil  # isort: skip
from pymavlink.dialects.v20 import ardupilotmega as mav  # isort: skip

T0_US = 1_700_000_000_000_000
UNKNOWN_ID = 77_777  # no dialect has it
assert UNKNOWN_ID not in mav.mavlink_map


def _messages(k: int) -> list[Any]:
    """One of each kind of field: float, every int width, double, int8/uint8/uint16/int16/float
    arrays, char[] (full, short, with bytes after a NUL), extension fields."""
    f = 0.25 * k
    return [
        mav.MAVLink_heartbeat_message(2, 12, 157, 6 << 16, 4, 3),
        mav.MAVLink_local_position_ned_message(k * 20, 1.5 + f, -2.25, -2.5 - f, 0.1, -0.2, 1e-7 * k),
        mav.MAVLink_attitude_quaternion_message(k * 20, 0.9, 0.1, -0.3, 0.2, 0.01, -0.02, 0.03, [0, 0, 0, 0]),
        mav.MAVLink_set_attitude_target_message(
            k, 3, 1, 7, [0.7071, 0.0, 0.0, -0.7071], 0.0, 0.0, 0.1, 0.55 + f
        ),
        mav.MAVLink_debug_float_array_message(
            10_000 * k, b"ql_ctl", k % 7, [float(i) * 0.5 - k for i in range(29)] + [0.0] * 29
        ),
        mav.MAVLink_statustext_message(6, b"mission started k=%d" % k, k, 0),
        mav.MAVLink_statustext_message(4, b"short\x00garbage after the NUL", 0, 0),
        mav.MAVLink_param_value_message(b"ABCDEFGHIJKLMNOP", 1.5 + k, 9, 300, k),  # char[16], no NUL
        mav.MAVLink_named_value_float_message(k, b"rise_gain", -3.5),
        mav.MAVLink_global_position_int_message(
            k, 473_977_420 + k, 85_455_940 - k, 488_000, 2500, -12, 34, -5, 35999
        ),
        mav.MAVLink_sys_status_message(
            onboard_control_sensors_present=0x3F,
            onboard_control_sensors_enabled=0x3F,
            onboard_control_sensors_health=0x1F,
            load=250,
            voltage_battery=16_100,
            current_battery=-1,
            battery_remaining=87,
            drop_rate_comm=12,
            errors_comm=0,
            errors_count1=0,
            errors_count2=0,
            errors_count3=0,
            errors_count4=9,
            onboard_control_sensors_present_extended=1,  # the extension fields
            onboard_control_sensors_enabled_extended=2,
            onboard_control_sensors_health_extended=3,
        ),
        mav.MAVLink_timesync_message(-(2**62) + k, 2**62 - k),
        mav.MAVLink_wheel_distance_message(
            time_usec=k, count=2, distance=[1e-300 * k, -2.5e300] + [0.0] * 14
        ),
        mav.MAVLink_memory_vect_message(0x1234, 1, 0, [-128, 127, -1] + [k] * 29),  # int8[32]
        mav.MAVLink_terrain_data_message(
            lat=-k, lon=k, grid_spacing=100, gridbit=k % 16, data=[-32768, 32767] * 8
        ),
        mav.MAVLink_battery_status_message(
            0, 1, 3, 250, [4100, 4090, 4080] + [65535] * 7, 1500, 900, 120, 75
        ),
        mav.MAVLink_gps_rtcm_data_message(3, 180, bytes(range(180))),  # uint8[180]
    ]


def _encoder(sysid: int, compid: int = 1, *, signed: bool = False) -> Any:
    enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signed:
        enc.signing.secret_key = bytes(range(32))
        enc.signing.link_id = 2
        enc.signing.timestamp = 1_000_000
        enc.signing.sign_outgoing = True
    return enc


def _record(t_us: int, packet: bytes) -> bytes:
    return struct.pack(">Q", t_us) + packet


def _v1_cut_to_base(msg: Any, enc: Any, base: int) -> bytes:
    """A MAVLink 1 packet as a MAVLink 1 sender really writes it: without the extension fields
    (pymavlink's own MAVLink 1 keeps them)."""
    packet = msg.pack(enc, force_mavlink1=True)
    payload = packet[6 : 6 + packet[1]][:base]
    header = bytes([0xFE, len(payload), *packet[2:6]])
    crc = mav.x25crc(header[1:] + payload)
    crc.accumulate(bytes([msg.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _mixed_packets(n: int = 30) -> list[tuple[int, bytes]]:
    """(t_us, packet): MAVLink 2 from sysid 1, MAVLink 1 from sysid 2 (pymavlink's, and one
    cut to its base length), signed MAVLink 2 from sysid 3, the controller's from 255/191."""
    plain, v1, signed, ctl = _encoder(1), _encoder(2), _encoder(3, signed=True), _encoder(255, 191)
    out: list[tuple[int, bytes]] = []
    t = T0_US
    for k in range(n):
        for m in _messages(k):
            t += 1000
            out.append((t, m.pack(ctl if m.msgname == "SET_ATTITUDE_TARGET" else plain)))
        for m in [m for m in _messages(k) if m.id < 256][:6]:  # MAVLink 1 ids are one byte
            t += 1000
            out.append((t, m.pack(v1, force_mavlink1=True)))
        for m in _messages(k)[5:9]:
            t += 1000
            out.append((t, m.pack(signed)))
    out.append((t + 1000, _v1_cut_to_base(_messages(0)[10], v1, 31)))
    return out


def _write(path: Path, packets: list[tuple[int, bytes]]) -> Path:
    path.write_bytes(b"".join(_record(t, p) for t, p in packets))
    return path


def _pymavlink_messages(path: Path) -> list[Any]:
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN"):
            out.append(m)
    log.close()
    return out


def _same_value(ours: Any, theirs: Any) -> bool:
    if isinstance(ours, np.ndarray):
        return [_py(x) for x in ours] == list(theirs)
    return _py(ours) == theirs


def _py(x: Any) -> Any:
    return x.decode("ascii", errors="replace") if isinstance(x, bytes) else x.item()


def _assert_matches_pymavlink(log: Tlog, ref: list[Any]) -> None:
    """Every column of every type equals pymavlink's decoding of the same messages."""
    assert log.stats.records == len(ref)
    for name, col in log.columns.items():
        theirs = [ref[i] for i in col.index.tolist()]
        assert all(m.get_type() == name for m in theirs), name
        for i, m in enumerate(theirs):
            assert col.sysid[i] == m.get_srcSystem() and col.compid[i] == m.get_srcComponent()
            assert abs(col.t_us[i] - m._timestamp * 1e6) < 2, name
            for field in m.get_fieldnames():
                assert _same_value(col.fields[field][i], getattr(m, field)), (name, i, field)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("mixed")
    packets = _mixed_packets()
    path = _write(tmp / "mixed.tlog", packets)
    return {"path": path, "packets": packets, "ref": _pymavlink_messages(path), "log": read_tlog(path)}


# --- decoding ------------------------------------------------------------------------------


def test_columns_equal_pymavlink_decoding(mixed: dict[str, Any]) -> None:
    log = mixed["log"]
    assert log.stats.problems() == []
    assert len(log.columns) == 16
    _assert_matches_pymavlink(log, mixed["ref"])
    col = log.columns["STATUSTEXT"]
    assert col.fields["text"].dtype == np.dtype("S50")
    assert col.fields["text"][1] == b"short"  # cut at the NUL, as pymavlink's str is
    assert log.columns["DEBUG_FLOAT_ARRAY"].fields["data"].shape == (30, 58)
    assert log.columns["SET_ATTITUDE_TARGET"].fields["q"].dtype == np.float32
    assert log.columns["WHEEL_DISTANCE"].fields["distance"].dtype == np.float64


def test_mavlink1_signed_and_the_base_length_packet(mixed: dict[str, Any]) -> None:
    stats = mixed["log"].stats
    assert stats.mavlink1 == 30 * 6 + 1 and stats.signed == 30 * 4
    sys_status = mixed["log"].columns["SYS_STATUS"]
    v1 = sys_status.sysid == 2
    assert v1.sum() == 1  # the extension fields of a MAVLink 1 packet cut to its base read as 0
    assert (
        sys_status.fields["battery_remaining"][v1][0] == 87 and sys_status.fields["errors_count4"][v1][0] == 9
    )
    assert sys_status.fields["onboard_control_sensors_health_extended"][v1][0] == 0
    assert sys_status.fields["onboard_control_sensors_health_extended"][~v1][0] == 3


def test_counts_equal_pymavlink_counting(mixed: dict[str, Any]) -> None:
    theirs: dict[tuple[int, int, str], int] = {}
    for m in mixed["ref"]:
        key = (m.get_srcSystem(), m.get_srcComponent(), m.get_type())
        theirs[key] = theirs.get(key, 0) + 1
    assert mixed["log"].counts == theirs
    stats = mixed["log"].stats
    assert stats.first_us == mixed["packets"][0][0] and stats.last_us == mixed["packets"][-1][0]


def test_asked_for_types_only_and_every_count(mixed: dict[str, Any]) -> None:
    log = read_tlog(mixed["path"], ["HEARTBEAT", "ATTITUDE", "statustext"])
    assert set(log.columns) == {"HEARTBEAT", "STATUSTEXT"}  # ATTITUDE is not in the log
    assert log.counts == mixed["log"].counts
    with pytest.raises(QuadlinkError, match="LOCAL_POSITON_NED"):
        read_tlog(mixed["path"], ["LOCAL_POSITON_NED"])


def test_packets_are_the_bytes_on_the_wire(mixed: dict[str, Any]) -> None:
    assert list(mixed["log"].packets()) == mixed["packets"]
    assert mixed["log"].t_us.tolist() == [t for t, _ in mixed["packets"]]


def test_a_log_quadlink_wrote(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    enc = _encoder(255, 191)
    with TlogWriter(path) as w:
        for k in range(20):
            for m in _messages(k)[:6]:
                w.write(m.pack(enc), t_unix_s=T0_US / 1e6 + k * 0.02)
    log = read_tlog(path)
    _assert_matches_pymavlink(log, _pymavlink_messages(path))
    assert log.stats.records == 120 and log.stats.problems() == []
    assert looks_like_tlog(path)


# --- damaged logs --------------------------------------------------------------------------


def _clean(n: int = 40) -> list[bytes]:
    """Records of a clean log, 1 ms apart."""
    enc = _encoder(1)
    msgs = _messages(0)[:5]
    return [_record(T0_US + 1000 * i, msgs[i % 5].pack(enc)) for i in range(n)]


def _read(tmp_path: Path, data: bytes) -> Tlog:
    path = tmp_path / "damaged.tlog"
    path.write_bytes(data)
    return read_tlog(path)


def _counters(log: Tlog) -> dict[str, Any]:
    s = log.stats
    return {
        "records": s.records,
        "bad_crc": s.bad_crc,
        "unknown_ids": s.unknown_ids,
        "skipped_bytes": s.skipped_bytes,
        "truncated_bytes": s.truncated_bytes,
        "clock_back": s.clock_back,
    }


def _expect(records: int, **problems: Any) -> dict[str, Any]:
    base = {"bad_crc": 0, "unknown_ids": {}, "skipped_bytes": 0, "truncated_bytes": 0, "clock_back": 0}
    return {"records": records, **base, **problems}


def _unknown_frame(t_us: int, payload_len: int = 12) -> bytes:
    """A well-formed MAVLink 2 frame of an id the dialect does not know (its CRC cannot be
    checked without the id's crc_extra)."""
    mid = UNKNOWN_ID
    header = bytes([0xFD, payload_len, 0, 0, 9, 1, 1, mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16])
    return _record(t_us, header + bytes(range(1, payload_len + 1)) + b"\x12\x34")


def test_truncated_last_record(tmp_path: Path) -> None:
    recs = _clean()
    log = _read(tmp_path, b"".join(recs)[:-5])
    assert _counters(log) == _expect(39, truncated_bytes=len(recs[-1]) - 5)
    assert log.stats.problems() == [f"an incomplete last record ({len(recs[-1]) - 5} bytes): the log was cut"]
    stamp_only = _read(tmp_path, b"".join(recs) + recs[0][:6])  # the cut inside a time stamp
    assert _counters(stamp_only) == _expect(40, truncated_bytes=6)


def test_flipped_bytes_are_bad_crcs(tmp_path: Path) -> None:
    recs = [bytearray(r) for r in _clean()]
    recs[10][20] ^= 0x40  # a payload byte
    log = _read(tmp_path, b"".join(recs))
    assert _counters(log) == _expect(39, bad_crc=1)
    assert log.stats.problems() == ["1 packet with a bad CRC"]
    assert T0_US + 10_000 not in log.t_us.tolist() and T0_US + 11_000 in log.t_us.tolist()
    recs[11][-1] ^= 0x01  # the next packet's CRC too: two bad ones in a row are still packets
    assert _counters(_read(tmp_path, b"".join(recs))) == _expect(38, bad_crc=2)


def test_a_corrupt_length_is_skipped_to_the_next_record(tmp_path: Path) -> None:
    recs = [bytearray(r) for r in _clean()]
    recs[7][9] = 3  # the payload length byte: the framing after it is wrong
    log = _read(tmp_path, b"".join(recs))
    assert _counters(log) == _expect(39, skipped_bytes=len(recs[7]))


def test_unknown_message_ids(tmp_path: Path) -> None:
    recs = _clean()
    data = (
        b"".join(recs[:5])
        + _unknown_frame(T0_US + 4500)
        + b"".join(recs[5:])
        + _unknown_frame(T0_US + 50_000)
    )
    log = _read(tmp_path, data)
    assert _counters(log) == _expect(40, unknown_ids={UNKNOWN_ID: 2})
    assert log.stats.problems() == [
        f"2 packets of ids the ardupilotmega dialect does not know: {UNKNOWN_ID} (x2)"
    ]


def test_garbage_in_the_middle_and_at_the_start(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    garbage = rng.integers(0, 256, 3000).astype(np.uint8)
    garbage[::37] = 0xFD  # many false starts for the resynchronisation to reject
    garbage[5::41] = 0xFE
    recs = _clean()
    data = garbage[:500].tobytes() + b"".join(recs[:20]) + garbage.tobytes() + b"".join(recs[20:])
    log = _read(tmp_path, data)
    assert _counters(log) == _expect(40, skipped_bytes=3500)
    assert log.t_us.tolist() == [T0_US + 1000 * i for i in range(40)]
    assert log.stats.problems() == ["3500 bytes of garbage skipped"]


def test_a_clock_jump_back_is_counted_and_kept_in_file_order(tmp_path: Path) -> None:
    enc = _encoder(1)
    msg = _messages(0)[1]
    stamps = [T0_US + 1000 * i for i in range(20)] + [T0_US - 10_000_000 + 1000 * i for i in range(20)]
    stamps[5] = stamps[4] - 500  # less than 1 ms back: jitter, not counted
    stamps[30] -= 5000
    log = _read(tmp_path, b"".join(_record(t, msg.pack(enc)) for t in stamps))
    assert _counters(log) == _expect(40, clock_back=2)
    assert log.t_us.tolist() == stamps
    assert log.columns["LOCAL_POSITION_NED"].index.tolist() == list(range(40))


def test_not_a_tlog(tmp_path: Path) -> None:
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    text = tmp_path / "notes.tlog"
    text.write_text("a text file\n" * 500)
    for path, why in ((empty, "the file is empty"), (text, "no MAVLink packet with a valid CRC")):
        with pytest.raises(QuadlinkError) as err:
            read_tlog(path)
        line = str(err.value)
        assert "\n" not in line and line.startswith(f"{path}: not a MAVLink telemetry log (.tlog): {why}")
        assert not looks_like_tlog(path)
    raw = tmp_path / "raw.bin"  # MAVLink without the time stamps is not a tlog either
    raw.write_bytes(b"".join(p for _, p in _mixed_packets(3)))
    with pytest.raises(QuadlinkError, match="not a MAVLink telemetry log"):
        read_tlog(raw)
    with pytest.raises(QuadlinkError, match=r"nope\.tlog: cannot read the log"):
        read_tlog(tmp_path / "nope.tlog")
    assert not looks_like_tlog(tmp_path / "nope.tlog")


def test_random_damage_never_stops_the_reading_nor_makes_up_packets(tmp_path: Path) -> None:
    recs = _clean(60)
    clean = b"".join(recs)
    originals = {r[8:] for r in recs}
    rng = np.random.default_rng(3)
    for trial in range(300):
        data = bytearray(clean)
        kind = trial % 3
        if kind == 0:  # a flipped byte: at most the record it is in, and the one after, lost
            data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        elif kind == 1:  # cut anywhere
            del data[int(rng.integers(100, len(data))) :]
        else:  # a burst of noise written over the log
            at = int(rng.integers(len(data) - 200))
            data[at : at + 150] = rng.integers(0, 256, 150).astype(np.uint8).tobytes()
        path = tmp_path / "fuzz.tlog"
        path.write_bytes(bytes(data))
        log = read_tlog(path, messages=[])
        assert {p for _, p in log.packets()} <= originals, trial
        if kind == 0:
            assert log.stats.records >= len(recs) - 2, (trial, _counters(log))


def test_plain_python_reads_the_same(tmp_path: Path) -> None:
    """QUADLINK_NO_JIT=1 (debugging) runs the same kernels uncompiled, with the same result."""
    recs = [bytearray(r) for r in _clean(30)]
    recs[3][20] ^= 1
    recs[9][9] = 2
    garbage = b"\xfd\x00garbage\xfe" * 3
    data = b"".join(recs[:12]) + _unknown_frame(T0_US + 11_500) + b"".join(recs[12:20]) + garbage
    data += b"".join(recs[20:])[:-3]
    path = tmp_path / "damaged.tlog"
    path.write_bytes(data)
    code = (
        "import sys; from quadlink.logs.tlog import read_tlog; s = read_tlog(sys.argv[1]).stats; "
        "print(s.records, s.bad_crc, s.unknown_ids, s.skipped_bytes, s.truncated_bytes)"
    )
    env = {**os.environ, "QUADLINK_NO_JIT": "1"}
    p = subprocess.run(
        [sys.executable, "-c", code, str(path)], env=env, capture_output=True, text=True, timeout=60
    )
    s = read_tlog(path).stats
    assert (
        p.stdout.split("\n")[0]
        == f"{s.records} {s.bad_crc} {s.unknown_ids} {s.skipped_bytes} {s.truncated_bytes}"
    )
    assert (s.records, s.bad_crc, s.unknown_ids) == (27, 1, {UNKNOWN_ID: 1})


# --- playback ------------------------------------------------------------------------------


@pytest.fixture
def receiver() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.setsockopt(socket.SOL_SOCKET, SCM_TIMESTAMPNS, 1)  # arrival times, for _received_at
    s.bind(("127.0.0.1", 0))
    try:
        yield s
    finally:
        s.close()


def _received(s: socket.socket) -> list[bytes]:
    s.setblocking(False)
    out = []
    while True:
        try:
            out.append(s.recv(65535))
        except BlockingIOError:
            return out


SCM_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux: SO_TIMESTAMPNS == SCM_TIMESTAMPNS


def _received_at(s: socket.socket) -> list[tuple[bytes, float]]:
    """What arrived, each with the kernel's arrival time [s] (SO_TIMESTAMPNS), however late read."""
    s.setblocking(False)
    out = []
    while True:
        try:
            data, anc, _, _ = s.recvmsg(65535, 256)
        except BlockingIOError:
            return out
        stamp = next(d for level, kind, d in anc if level == socket.SOL_SOCKET and kind == SCM_TIMESTAMPNS)
        sec, nsec = struct.unpack("qq", stamp[:16])
        out.append((data, sec + nsec * 1e-9))


def test_playback_sends_every_packet_unchanged_in_time(tmp_path: Path, receiver: socket.socket) -> None:
    packets = [(t, p) for t, p in _mixed_packets(2)]
    span = 1.6  # [s] over the log's packets, 2 ms apart... spread them out to it
    stamped = [(T0_US + int(span * 1e6 * i / (len(packets) - 1)), p) for i, (_, p) in enumerate(packets)]
    path = _write(tmp_path / "play.tlog", stamped)
    log = read_tlog(path)
    calls: list[tuple[float, float]] = []
    t = time.monotonic()
    t_unix = time.time()  # the kernel's arrival stamps are on this clock
    stats = playback.play(
        log.packets(),
        f"udpout:127.0.0.1:{receiver.getsockname()[1]}",
        speed=4.0,
        progress=lambda done, total: calls.append((done, total)),
        total_s=playback.span_s(log.t_us.tolist()),
    )
    elapsed = time.monotonic() - t
    got = _received_at(receiver)
    assert [p for p, _ in got] == [p for _, p in stamped]
    assert stats.packets == len(stamped) and stats.skipped == 0
    # No packet left before its time (the kernel's arrival stamps): a loaded machine can only
    # make them later, so no wall-clock window is asked for (how late is the benchmarks' business).
    arrived = np.array([a for _, a in got]) - t_unix
    due = (np.array([t for t, _ in stamped]) - stamped[0][0]) * 1e-6 / 4.0
    assert np.all(arrived >= due - 0.002), float(np.min(arrived - due))
    assert 2 <= len(calls) <= elapsed * 10 + 2 and calls[-1] == pytest.approx((span, span))


def test_playback_of_some_systems_only(receiver: socket.socket) -> None:
    packets = _mixed_packets(2)
    url = f"udpout:127.0.0.1:{receiver.getsockname()[1]}"
    stats = playback.play(packets, url, speed=100.0, sysids={1, 3}, exclude_sysids={3})
    sent = [p for _, p in packets if playback.sysid_of(p) == 1]
    assert _received(receiver) == sent
    assert (stats.packets, stats.skipped) == (len(sent), len(packets) - len(sent))


def test_playback_stops_when_asked_and_refuses_a_bad_speed(receiver: socket.socket) -> None:
    url = f"udpout:127.0.0.1:{receiver.getsockname()[1]}"
    packets = [(T0_US + 5_000_000 * i, p) for i, (_, p) in enumerate(_mixed_packets(1)[:10])]
    # Asked to stop once the first packet has arrived, long before the second is due (5 s).
    stats = playback.play(packets, url, stop=lambda: bool(select.select([receiver], [], [], 0)[0]))
    assert stats.packets == 1 and len(_received(receiver)) == 1
    for speed in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(QuadlinkError, match="speed"):
            playback.play(packets, url, speed=speed)
    with pytest.raises(QuadlinkError, match="nowhere"):
        playback.play(packets, "nowhere")


def test_playback_plays_a_long_gap_short(receiver: socket.socket) -> None:
    """Two sessions appended to one log (hours apart) do not make the playback wait hours."""
    url = f"udpout:127.0.0.1:{receiver.getsockname()[1]}"
    pkt = _mixed_packets(1)[0][1]
    packets = [(T0_US, pkt), (T0_US + 3_600_000_000, pkt), (T0_US + 3_600_100_000, pkt)]
    t = time.monotonic()
    t_unix = time.time()
    playback.play(packets, url, speed=10.0, max_gap_s=1.0)
    # At least the capped gap (1 s at 10x) and the last 0.1 s, and nowhere near the hour's
    # 360 s at 10x: a hang guard, not a timing window.
    assert 0.1 <= time.monotonic() - t < 60.0
    got = _received_at(receiver)
    assert len(got) == 3 and got[1][1] - t_unix >= 0.1 - 0.002 and got[2][1] - t_unix >= 0.11 - 0.002
    assert playback.span_s([t for t, _ in packets], 1.0) == pytest.approx(1.1)
