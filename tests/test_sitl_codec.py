"""sitl_mock's whole-datagram decoder gives what pymavlink's own parser gives, or hands the
datagram back to it (None) when the datagram is anything but whole MAVLink 2 packets."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl_mock.packer import PACKERS
from sitl_mock.vehiclelink import whole_packets


def _codec() -> Any:
    return mav.MAVLink(None, srcSystem=255, srcComponent=190)


def _parsed(data: bytes) -> list[Any]:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def _datagram() -> bytes:
    enc = _codec()
    packets = [
        enc.set_attitude_target_encode(1234, 1, 1, 7, [0.9, 0.1, -0.2, 0.3], 0.0, 0.0, 0.0, 0.55),
        enc.heartbeat_encode(6, 8, 0, 0, 4),
        # a payload ending in zeros: MAVLink 2 sends it truncated
        enc.set_attitude_target_encode(1254, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0),
        enc.timesync_encode(0, 77),
    ]
    return b"".join(bytes(p.pack(enc)) for p in packets)


def test_whole_packets_decode_as_pymavlinks_parser_does() -> None:
    data = _datagram()
    got = whole_packets(mav.MAVLink(None), data)
    want = _parsed(data)
    assert got is not None and len(got) == len(want) == 4
    for a, b in zip(got, want, strict=True):
        assert a.get_type() == b.get_type() and a.to_dict() == b.to_dict()
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(),
            b.get_srcComponent(),
            b.get_seq(),
        )


def test_anything_else_goes_back_to_the_parser() -> None:
    data = _datagram()
    flipped = bytearray(data)
    flipped[20] ^= 0x40  # inside the first payload: its CRC fails
    enc = _codec()
    enc1 = bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(enc, force_mavlink1=True))
    for bad in (data[:-3], bytes(flipped), enc1 + data, b"\x00" + data, b"\xfd\x09\x80" + data[3:]):
        assert whole_packets(mav.MAVLink(None), bad) is None, bad[:4]
    assert whole_packets(mav.MAVLink(None), b"") == []


def test_a_signed_packet_is_whole_too() -> None:
    enc = _codec()
    enc.signing.secret_key = bytes(range(32))
    enc.signing.link_id = 1
    enc.signing.sign_outgoing = True
    enc.signing.timestamp = 1
    data = bytes(enc.set_attitude_target_encode(5, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(enc))
    got = whole_packets(mav.MAVLink(None), data)
    assert got is not None and got[0].get_type() == "SET_ATTITUDE_TARGET"
    assert bytes(got[0].get_msgbuf()) == data


def _send_bytes(codec: Any, name: str, *fields: Any) -> bytes:
    out: list[bytes] = []

    class Sink:
        def write(self, data: bytes) -> None:
            out.append(bytes(data))

    codec.file = Sink()
    getattr(codec, f"{name.lower()}_send")(*fields)
    return out[0]


def test_the_packer_writes_what_pymavlinks_send_writes() -> None:
    cases = {
        "ATTITUDE": [(123456, 0.1, -0.2, 3.0, 0.01, -0.02, 0.5), (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)],
        "ATTITUDE_QUATERNION": [
            (99, 0.99, 0.01, -0.1, 0.05, 0.3, 0.2, -0.1, [0.0, 0.0, 0.0, 0.0]),
            (2**32 - 1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.5, 0.0, 0.0, 0.0]),
        ],
        "LOCAL_POSITION_NED": [(20, 1.5, -2.25, -10.0, 0.1, 0.2, -0.3), (1, float("nan"), 0, 0, 0, 0, 0)],
        "GLOBAL_POSITION_INT": [(20, 473977418, 85455939, 488000, 10000, -12, 5, 0, 35999)],
        "ATTITUDE_TARGET": [
            (7, 0b111, [0.9, 0.1, 0.2, 0.3], 0.0, 0.0, 0.0, 0.6),
            (7, 0, [1, 0, 0, 0], 0, 0, 0, 0),
        ],
    }
    ours, theirs = (
        mav.MAVLink(None, srcSystem=3, srcComponent=1),
        mav.MAVLink(None, srcSystem=3, srcComponent=1),
    )
    ours.seq = theirs.seq = 250  # across the sequence number's wrap
    for _ in range(2):
        for name, rows in cases.items():
            for fields in rows:
                want = _send_bytes(theirs, name, *fields)
                assert PACKERS[name].pack(ours, *fields) == want, (name, fields)
    assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == (
        theirs.seq,
        theirs.total_packets_sent,
        theirs.total_bytes_sent,
    )
