"""MAVLink 2 message signing: the signature, the timestamps we sign with, and the verdict on
every signed packet received (https://mavlink.io/en/guide/message_signing.html).

Pure code on packet bytes (no sockets, no pymavlink), so that it is tested on its own and the
links only ask it. A packet's signature block is 13 bytes after its CRC: link id (1 byte),
timestamp (48 bits, little endian, 10 us units since 2015-01-01 GMT), and the first 6 bytes of
sha256(key + the packet up to and including the timestamp).

The order of the checks is the point (DESIGN.md s8): pymavlink records a stream's timestamp
before it checks the signature, so one forged packet with a future timestamp makes it refuse
the genuine stream. Here the signature is checked first, and only a packet that passes moves
any timestamp.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from collections.abc import Callable

EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 GMT
UNITS_PER_S = 100_000  # 10 us
MAX_BEHIND = 6_000_000  # one minute: how far a packet's timestamp may be behind ours
BLOCK_LEN = 13
KEY_LEN = 32
IFLAG_SIGNED = 0x01
MAX_TIMESTAMP = (1 << 48) - 1
MAX_STREAMS = 1024  # (sysid, compid, link id) tuples kept; a flood of new ones cannot grow memory

# Verdicts
ACCEPTED = "accepted"
UNSIGNED = "unsigned"  # a key is configured and the packet carries no signature
NO_KEY = "signed, no key"  # the packet is signed and no key is configured: it cannot be checked
BAD_SIGNATURE = "bad signature"  # signed with another key, or altered
REPLAYED = "replayed"  # not newer than the last accepted of its stream
TOO_OLD = "too old"  # more than a minute behind the newest timestamp of the link

Clock = Callable[[], int]


def timestamp_of_unix(unix_s: float) -> int:
    """A signing timestamp [10 us since 2015-01-01] of a Unix time [s]."""
    return max(0, int((unix_s - EPOCH_UNIX_S) * UNITS_PER_S))


def wall_clock() -> int:
    return timestamp_of_unix(time.time())


def is_signed(packet: bytes | bytearray) -> bool:
    """A MAVLink 2 packet with the signed flag (and room for the block)."""
    return len(packet) >= 12 + BLOCK_LEN and packet[0] == 0xFD and bool(packet[2] & IFLAG_SIGNED)


def fields(packet: bytes | bytearray) -> tuple[int, int, int, int]:
    """(sysid, compid, link id, timestamp) of a signed packet."""
    block = packet[-BLOCK_LEN:]
    return packet[5], packet[6], block[0], int.from_bytes(block[1:7], "little")


def signature(key: bytes, signed_part: bytes | bytearray) -> bytes:
    """The 6-byte signature of everything up to and including the timestamp."""
    return hashlib.sha256(bytes(key) + bytes(signed_part)).digest()[:6]


def signature_ok(key: bytes, packet: bytes | bytearray) -> bool:
    if not is_signed(packet):
        return False
    return hmac.compare_digest(signature(key, packet[:-6]), bytes(packet[-6:]))


def timestamp_verdict(timestamp: int, stream_last: int | None, newest: int) -> str:
    """The spec's timestamp rules for a packet whose signature has verified: newer than the
    last accepted packet of its stream, and not more than a minute behind the newest
    timestamp of the link (ours, or the newest accepted)."""
    if stream_last is not None and timestamp <= stream_last:
        return REPLAYED
    if timestamp + MAX_BEHIND < newest:
        return TOO_OLD
    return ACCEPTED


def key_problem(key: bytes) -> str | None:
    return None if len(key) == KEY_LEN else f"expected a {KEY_LEN}-byte key, got {len(key)} bytes"


class LinkSigning:
    """One link's signing state: the key, our link id, the timestamp we sign with, and the
    newest accepted timestamp of every stream heard. ``clock`` gives the current time as a
    signing timestamp (``wall_clock``; tests pass their own)."""

    def __init__(self, key: bytes, link_id: int = 0, clock: Clock = wall_clock) -> None:
        problem = key_problem(key)
        if problem is not None:
            raise ValueError(problem)
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id: expected 0-255, got {link_id}")
        self.key = bytes(key)
        self.link_id = link_id
        self._clock = clock
        self.newest = 0  # ours or the newest accepted, whichever is later
        self.streams: dict[tuple[int, int, int], int] = {}

    @property
    def timestamp(self) -> int:
        """The timestamp the next packet we send carries: the clock, never behind the last one
        sent nor behind the newest accepted (the spec's rule), so it never goes backwards."""
        return min(MAX_TIMESTAMP, max(self.newest, self._clock()))

    def sent(self, timestamp: int) -> None:
        """A packet went out with this timestamp: the next one must be later."""
        self.newest = max(self.newest, timestamp + 1)

    def verify(self, packet: bytes | bytearray) -> str:
        """The verdict on one received packet; only an accepted one changes the state."""
        if not is_signed(packet):
            return UNSIGNED
        if not signature_ok(self.key, packet):
            return BAD_SIGNATURE
        sysid, compid, link_id, ts = fields(packet)
        stream = (sysid, compid, link_id)
        verdict = timestamp_verdict(ts, self.streams.get(stream), self.timestamp)
        if verdict != ACCEPTED:
            return verdict
        if stream not in self.streams and len(self.streams) >= MAX_STREAMS:
            self.streams.pop(next(iter(self.streams)))
        self.streams[stream] = ts
        self.newest = max(self.newest, ts)
        return ACCEPTED

    def __repr__(self) -> str:  # never the key
        return f"LinkSigning(link_id={self.link_id}, streams={len(self.streams)})"
