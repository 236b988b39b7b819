"""The compiled half of the ``.tlog`` reader (``quadlink.logs.tlog``): one pass over the
file's bytes for every record's framing and CRC, going on past bad data at the next good
record; then the records grouped by message type, and one type's payloads gathered into
columns.

A record is the 8-byte big-endian microsecond unix time, then one MAVLink 1 or 2 packet. The
kernels take the file as a uint8 array and the dialect as tables (msgid -> dialect index,
crc_extra by index), so they know nothing of pymavlink. They are compiled by the project's JIT
wrapper (``quadlink.control.jit``; plain Python with ``QUADLINK_NO_JIT=1``) and call only each
other and read only this module's constants, so numba's own check of this file's time stamp
keeps their on-disk cache right. Names keep their leading underscore: they are tlog.py's
internals, not an API.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import kernel

_STAMP = 8  # the big-endian microsecond time in front of every packet
_SIGNATURE = 13
_CLOCK_BACK_US = 1000  # records of several links interleave a little out of order: not a jump
_NEAR_US = 86_400_000_000  # a stamp this close to the last good one is a record, not noise

# flags of an accepted record
_F_V1 = 1
_F_SIGNED = 2

# counters the kernel returns, by index
_BAD_CRC, _SKIPPED, _TRUNCATED, _CLOCK_BACK, _SIGNED, _MAVLINK1, _N_COUNTERS = range(7)


# --- the file's framing, compiled -------------------------------------------------------


def _crc_tables() -> NDArray[np.int64]:
    """X.25 (CRC-16/MCRF4XX, reflected polynomial 0x8408) as four tables, for four bytes a
    step (twice the speed of a byte a step: the steps' table reads no longer wait on each
    other). int64, as numba makes a float of an int64 mixed with an unsigned number."""
    tables = np.zeros((4, 256), np.int64)
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        tables[0, b] = crc
    for k in range(1, 4):
        tables[k] = (tables[k - 1] >> 8) ^ tables[0, tables[k - 1] & 0xFF]
    return tables


_CRC_TABLES = _crc_tables()


@kernel
def _crc(buf: Any, start: int, end: int, extra: int, t: Any) -> Any:
    """The MAVLink checksum of ``buf[start:end]`` followed by the message's crc_extra byte."""
    crc = 0xFFFF
    i = start
    while i + 4 <= end:
        x = crc ^ (np.int64(buf[i]) | (np.int64(buf[i + 1]) << 8))
        crc = t[3, x & 0xFF] ^ t[2, x >> 8] ^ t[1, np.int64(buf[i + 2])] ^ t[0, np.int64(buf[i + 3])]
        i += 4
    while i < end:
        crc = (crc >> 8) ^ t[0, (crc ^ np.int64(buf[i])) & 0xFF]
        i += 1
    return (crc >> 8) ^ t[0, (crc ^ extra) & 0xFF]


@kernel
def _frame(buf: Any, p: int, n: int) -> tuple[Any, Any, Any, Any, Any]:
    """The packet of the record at ``p``: (record length, header length, payload length,
    msgid, flags). Record length -1: no magic byte there; -2: the file ends in its header."""
    q = p + 8
    magic = np.int64(buf[q])
    if magic == 0xFD:
        if q + 10 > n:
            return -2, 10, 0, 0, 0
        plen = np.int64(buf[q + 1])
        signed = np.int64(buf[q + 2]) & 1
        msgid = np.int64(buf[q + 7]) | (np.int64(buf[q + 8]) << 8) | (np.int64(buf[q + 9]) << 16)
        return 8 + 10 + plen + 2 + 13 * signed, 10, plen, msgid, 2 * signed
    if magic == 0xFE:
        if q + 6 > n:
            return -2, 6, 0, 0, 1
        plen = np.int64(buf[q + 1])
        return 8 + 6 + plen + 2, 6, plen, np.int64(buf[q + 5]), 1
    return -1, 0, 0, 0, 0


@kernel
def _code(msgid: int, blocks: Any, codes: Any) -> int:
    """The dialect's index of ``msgid``, or -1: a two-level table, as msgids are 24 bits but
    the dialect uses a few hundred of them in a handful of 256-id blocks."""
    b = int(blocks[msgid >> 8])
    if b < 0:
        return -1
    return int(codes[b, msgid & 0xFF])


@kernel
def _stamp(buf: Any, p: int) -> Any:
    """The big-endian time stamp at ``p``, read as a signed 64-bit number the same way
    compiled or not (a stamp past 2**63 is noise)."""
    t = np.int64(buf[p])
    if t >= 128:
        t -= 256
    for i in range(1, 8):
        t = t * 256 + np.int64(buf[p + i])
    return t


@kernel
def _good(buf: Any, p: int, n: int, blocks: Any, codes: Any, extras: Any, table: Any) -> int:
    """The length of the record at ``p`` if it is whole, of a known id and its CRC is
    right, else 0."""
    if p + 9 > n:
        return 0
    total, hdr, plen, msgid, _ = _frame(buf, p, n)
    if total < 0 or p + total > n:
        return 0
    c = _code(msgid, blocks, codes)
    if c < 0:
        return 0
    end = p + 8 + hdr + plen
    crc = np.int64(buf[end]) | (np.int64(buf[end + 1]) << 8)
    if _crc(buf, p + 9, end, int(extras[c]), table) != crc:
        return 0
    return total


@kernel
def _resync(buf: Any, p: int, n: int, blocks: Any, codes: Any, extras: Any, table: Any) -> int:
    """The first offset after ``p`` where a good record starts, or -1."""
    for q in range(p + 1, n - 15):  # the shortest record is 16 bytes
        m = buf[q + 8]
        if (m == 0xFD or m == 0xFE) and _good(buf, q, n, blocks, codes, extras, table) > 0:
            return q
    return -1


@kernel
def _plausible_next(
    buf: Any, p: int, q: int, n: int, blocks: Any, codes: Any, extras: Any, table: Any
) -> bool:
    """Whether a packet we cannot check (bad CRC, unknown id) at ``p`` is a packet all the
    same: its length leads to the end of the file, or to another record, good or with a
    time stamp near its own (two bad packets in a row)."""
    if q == n or n - q < 9:
        return q <= n
    m = buf[q + 8]
    if m != 0xFD and m != 0xFE:
        return False
    if _good(buf, q, n, blocks, codes, extras, table) > 0:
        return True
    return abs(_stamp(buf, q) - _stamp(buf, p)) < _NEAR_US


@kernel
def _scan(buf: Any, blocks: Any, codes: Any, extras: Any, table: Any) -> tuple[Any, ...]:
    """Every record of the file: the accepted ones as arrays (record offset, time stamp,
    dialect index, payload length, flags, sysid, compid), the problem counters and the ids
    of the packets the dialect does not know."""
    n = buf.shape[0]
    cap = n // 16 + 1  # the shortest record (MAVLink 1, empty payload) is 16 bytes
    off = np.empty(cap, np.int64)
    t_us = np.empty(cap, np.int64)
    code = np.empty(cap, np.int16)
    plen = np.empty(cap, np.uint8)
    flags = np.empty(cap, np.uint8)
    sysid = np.empty(cap, np.uint8)
    compid = np.empty(cap, np.uint8)
    unknown = np.empty(cap, np.int32)
    counters = np.zeros(_N_COUNTERS, np.int64)
    k = 0
    nu = 0
    last_t = 0
    p = 0
    while p < n:
        rem = n - p
        if rem < 9:
            counters[_TRUNCATED] += rem
            break
        total, hdr, pl, msgid, fl = _frame(buf, p, n)
        if total == -2 or (total > 0 and total > rem):
            # the file ends inside this record, unless a whole one starts in what is left
            q = _resync(buf, p, n, blocks, codes, extras, table)
            if q < 0:
                counters[_TRUNCATED] += rem
                break
            counters[_SKIPPED] += q - p
            p = q
            continue
        if total > 0:
            c = _code(msgid, blocks, codes)
            end = p + 8 + hdr + pl
            ok = False
            if c >= 0:
                crc = np.int64(buf[end]) | (np.int64(buf[end + 1]) << 8)
                ok = _crc(buf, p + 9, end, int(extras[c]), table) == crc
            if ok:
                t = _stamp(buf, p)
                if k > 0 and t < last_t - _CLOCK_BACK_US:
                    counters[_CLOCK_BACK] += 1
                last_t = t
                off[k] = p
                t_us[k] = t
                code[k] = c
                plen[k] = pl
                flags[k] = fl
                if fl & _F_V1:
                    sysid[k] = buf[p + 11]
                    compid[k] = buf[p + 12]
                    counters[_MAVLINK1] += 1
                else:
                    sysid[k] = buf[p + 13]
                    compid[k] = buf[p + 14]
                    if fl & _F_SIGNED:
                        counters[_SIGNED] += 1
                k += 1
                p += total
                continue
            if _plausible_next(buf, p, p + total, n, blocks, codes, extras, table):
                if c < 0:
                    unknown[nu] = msgid
                    nu += 1
                else:
                    counters[_BAD_CRC] += 1
                p += total
                continue
        # garbage, or a packet whose length cannot be right: on to the next good record
        q = _resync(buf, p, n, blocks, codes, extras, table)
        if q < 0:
            counters[_SKIPPED] += rem
            break
        counters[_SKIPPED] += q - p
        p = q
    # views, not copies: the arrays' pages past k were never touched, so they cost no memory
    return off[:k], t_us[:k], code[:k], plen[:k], flags[:k], sysid[:k], compid[:k], counters, unknown[:nu]


@kernel
def _first_record(buf: Any, limit: int, blocks: Any, codes: Any, extras: Any, table: Any) -> int:
    """The offset of the first good record starting before ``limit`` that another good record
    follows (or that is the whole file, give or take a cut one after it), or -1. One good
    record alone is not enough: in a raw MAVLink stream every packet has 8 bytes before it."""
    n = buf.shape[0]
    for q in range(0, min(limit, n - 15)):
        m = buf[q + 8]
        if m != 0xFD and m != 0xFE:
            continue
        total = _good(buf, q, n, blocks, codes, extras, table)
        if total == 0:
            continue
        if _good(buf, q + total, n, blocks, codes, extras, table) > 0 or (q == 0 and n - total < 18):
            return q
    return -1


@kernel
def _group(code: Any, ntypes: int) -> tuple[Any, Any]:
    """A stable counting sort of the records by dialect index: ``order[starts[c]:starts[c+1]]``
    are the records of type ``c`` in file order."""
    starts = np.zeros(ntypes + 1, np.int64)
    for i in range(code.shape[0]):
        starts[int(code[i]) + 1] += 1
    for c in range(ntypes):
        starts[c + 1] += starts[c]
    fill = starts[:-1].copy()
    order = np.empty(code.shape[0], np.int64)
    for i in range(code.shape[0]):
        c = int(code[i])
        order[fill[c]] = i
        fill[c] += 1
    return order, starts


@kernel
def _gather(buf: Any, start: Any, length: Any, size: int, fields: Any, total: int) -> Any:
    """The messages ``buf[start[i]:start[i] + length[i]]`` of one type, each field gathered
    into a block of its own: one allocation, every column contiguous and aligned, with no
    second copy. ``fields`` rows: (offset in the payload, size, block start, is text) [bytes];
    field ``f`` of message ``i`` lands at ``block start + i * size``. Payloads are zero past
    their end (MAVLink 2 drops a payload's trailing zeros) and text from its first NUL on
    (pymavlink ends a char[] field there, whatever follows)."""
    out = np.empty(total, np.uint8)
    row = np.empty(256, np.uint8)
    for i in range(start.shape[0]):
        a = start[i]
        k = size if length[i] > size else np.int64(length[i])
        for j in range(k):  # loops, not slices: slices take numba seconds longer to compile
            row[j] = buf[a + j]
        for j in range(k, size):
            row[j] = 0
        for f in range(fields.shape[0]):
            o = fields[f, 0]
            n = fields[f, 1]
            dst = fields[f, 2] + i * n
            if fields[f, 3]:
                ended = False
                for j in range(n):
                    ended = ended or row[o + j] == 0
                    out[dst + j] = 0 if ended else row[o + j]
            elif n == 4:  # most fields: unrolled, a slice's set-up costs more than the copy
                out[dst] = row[o]
                out[dst + 1] = row[o + 1]
                out[dst + 2] = row[o + 2]
                out[dst + 3] = row[o + 3]
            elif n == 1:
                out[dst] = row[o]
            elif n == 2:
                out[dst] = row[o]
                out[dst + 1] = row[o + 1]
            else:
                for j in range(n):
                    out[dst + j] = row[o + j]
    return out


# --- where the accepted records are ----------------------------------------------------


@dataclass
class _Records:
    """Where each accepted packet is in the file's bytes."""

    data: bytes  # the whole file
    offset: NDArray[np.int64]  # (n,) where the record starts (its time stamp) [bytes]
    plen: NDArray[np.uint8]  # (n,) the payload's length on the wire [bytes]
    flags: NDArray[np.uint8]  # (n,) _F_V1 | _F_SIGNED
    t_us: NDArray[np.int64]  # (n,) the record's time stamp [us since the unix epoch]

    def payload(self, rows: NDArray[np.int64]) -> NDArray[np.int64]:
        """Where the payloads of these records start [bytes]."""
        return self.offset[rows] + np.where(self.flags[rows] & _F_V1, _STAMP + 6, _STAMP + 10)

    def packets(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Where each packet starts (its magic byte) and its length, signature included [bytes]."""
        v1 = (self.flags & _F_V1) != 0
        signed = (self.flags & _F_SIGNED) != 0
        length = np.where(v1, 6 + 2, 10 + 2) + np.where(signed, _SIGNATURE, 0) + self.plen
        return self.offset + _STAMP, length.astype(np.int64)
