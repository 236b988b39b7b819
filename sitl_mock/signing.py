"""The vehicles' MAVLink 2 signing, written apart from quadlink's on purpose (one bug must not
cancel itself out between the two ends), as an autopilot's C library does it: the signature is
checked first, and only a packet that passes moves a stream's timestamp. (pymavlink records
the timestamp before it checks: one forged packet with a future timestamp would lock the
genuine stream out.)

Signature block, after the CRC: link id (1 byte), timestamp (6 bytes, little endian, 10 us
since 2015-01-01), sha256(key + everything before the signature)[:6].
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

SIGNED_FLAG = 0x01
TAIL = 13
MINUTE = 60 * 100_000
UNIX_2015 = 1420070400.0

OK = "ok"
NOT_SIGNED = "unsigned"
WRONG_KEY = "bad signature"
REPLAY = "replayed"
STALE = "too old"


def now_stamp() -> int:
    return int((time.time() - UNIX_2015) * 1e5)


def rekeyed(key: bytes) -> bytes:
    """The other key a ``rekey`` fault switches a vehicle to (deterministic, never the key)."""
    return hashlib.sha256(b"sitl_mock rekey" + key).digest()


def _signed(buf: bytes | bytearray) -> bool:
    return len(buf) > 12 + TAIL and buf[0] == 0xFD and buf[2] & SIGNED_FLAG == SIGNED_FLAG


def genuine(key: bytes, buf: bytes | bytearray) -> bool:
    """The signature verifies with key (nothing about timestamps)."""
    if not _signed(buf):
        return False
    want = hashlib.sha256(key + bytes(buf[:-6])).digest()[:6]
    return hmac.compare_digest(want, bytes(buf[-6:]))


@dataclass
class Signer:
    """A vehicle's key, its outgoing timestamp (wall clock, always forward) and its streams."""

    key: bytes
    clock: Callable[[], int] = now_stamp
    local: int = 0  # the newest of what we sent and what we accepted
    last: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def outgoing(self) -> int:
        return max(self.local, self.clock())

    def used(self, stamp: int) -> None:
        self.local = max(self.local, stamp)

    def judge(self, buf: bytes | bytearray) -> str:
        if not _signed(buf):
            return NOT_SIGNED
        if not genuine(self.key, buf):
            return WRONG_KEY
        link_id = buf[-TAIL]
        (stamp,) = struct.unpack("<Q", bytes(buf[-12:-6]) + b"\0\0")
        who = (buf[5], buf[6], link_id)
        if who in self.last and stamp <= self.last[who]:
            return REPLAY
        if stamp + MINUTE < self.outgoing():
            return STALE
        if len(self.last) >= 512 and who not in self.last:
            del self.last[next(iter(self.last))]  # bounded: the oldest stream heard goes
        self.last[who] = stamp
        self.local = max(self.local, stamp)
        return OK
