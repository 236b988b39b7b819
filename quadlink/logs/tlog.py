"""Read a MAVLink telemetry log (``.tlog``) fast, and whatever state it is in.

A ``.tlog`` is a sequence of records: the 8-byte big-endian microsecond unix time, then one
MAVLink 1 or 2 packet. quadlink (``flightlog.TlogWriter``), MAVProxy, QGroundControl and
pymavlink all write it. A compiled kernel walks the whole file once for the framing and the
CRC; then each wanted message type is decoded at once, every field of every message of the
type gathered into a column of its own (the layout of the fields comes from the struct format
pymavlink itself decodes the message with). A 30-minute log of a seven-vehicle formation
(200 MB, 2.6 million messages) reads in about a second, where pymavlink's mavlogdump.py takes
three minutes (benchmarks/bench_replay.py).

Bad data never stops the reading: a truncated last record, a packet with a bad CRC, an id the
dialect does not know, garbage in the middle, a clock that jumps back are each counted in
``TlogStats`` and the reading goes on at the next record.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from ..errors import QuadlinkError

SNIFF_BYTES = 64 * 1024  # a tlog has a whole record this early, or it is not a tlog
_SNIFF_READ = SNIFF_BYTES + 600  # whole: two records that start late in the window
_STAMP = 8  # the big-endian microsecond time in front of every packet
_SIGNATURE = 13
_CLOCK_BACK_US = 1000  # records of several links interleave a little out of order: not a jump
_NEAR_US = 86_400_000_000  # a stamp this close to the last good one is a record, not noise

# flags of an accepted record
_F_V1 = 1
_F_SIGNED = 2

# counters the kernel returns, by index
_BAD_CRC, _SKIPPED, _TRUNCATED, _CLOCK_BACK, _SIGNED, _MAVLINK1, _N_COUNTERS = range(7)


def _cache_dir() -> str | None:
    """Where numba keeps these kernels' machine code: one place, whatever was imported first
    (quadlink.control points numba's cache at a folder keyed on the control code, which would
    recompile these at every edit there). None: numba's choice (NUMBA_CACHE_DIR, if set)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    here = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "quadlink" / "tlog-numba"
    try:
        here.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return str(here)


def _jit() -> Callable[[Any], Any]:
    """numba's ``njit(cache=True)``, or nothing with ``QUADLINK_NO_JIT=1`` (as the control
    kernels do): the same code then runs as plain Python, slowly, for debugging.

    numba keys its on-disk cache on this file's time stamp, and every kernel here calls only
    kernels in this file, so an edit anywhere in them recompiles them all."""
    if os.environ.get("QUADLINK_NO_JIT"):
        return lambda fn: fn
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return lambda fn: fn
    compile_ = numba.njit(cache=True, nogil=True)
    where = _cache_dir()

    def kernel(fn: Callable[..., Any]) -> Any:
        # numba picks a function's cache folder when it is decorated, from its config
        saved = getattr(numba.config, "CACHE_DIR", "")
        if where is not None:
            setattr(numba.config, "CACHE_DIR", where)  # noqa: B010 (not in its stubs)
        try:
            return compile_(fn)
        finally:
            setattr(numba.config, "CACHE_DIR", saved)  # noqa: B010

    return kernel


_kernel = _jit()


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


@_kernel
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


@_kernel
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


@_kernel
def _code(msgid: int, blocks: Any, codes: Any) -> int:
    """The dialect's index of ``msgid``, or -1: a two-level table, as msgids are 24 bits but
    the dialect uses a few hundred of them in a handful of 256-id blocks."""
    b = int(blocks[msgid >> 8])
    if b < 0:
        return -1
    return int(codes[b, msgid & 0xFF])


@_kernel
def _stamp(buf: Any, p: int) -> Any:
    """The big-endian time stamp at ``p``, read as a signed 64-bit number the same way
    compiled or not (a stamp past 2**63 is noise)."""
    t = np.int64(buf[p])
    if t >= 128:
        t -= 256
    for i in range(1, 8):
        t = t * 256 + np.int64(buf[p + i])
    return t


@_kernel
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


@_kernel
def _resync(buf: Any, p: int, n: int, blocks: Any, codes: Any, extras: Any, table: Any) -> int:
    """The first offset after ``p`` where a good record starts, or -1."""
    for q in range(p + 1, n - 15):  # the shortest record is 16 bytes
        m = buf[q + 8]
        if (m == 0xFD or m == 0xFE) and _good(buf, q, n, blocks, codes, extras, table) > 0:
            return q
    return -1


@_kernel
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


@_kernel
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


@_kernel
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


@_kernel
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


@_kernel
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


# --- the dialect, as tables --------------------------------------------------------------

_NUMPY_OF_STRUCT = {
    "d": "<f8",
    "f": "<f4",
    "Q": "<u8",
    "q": "<i8",
    "I": "<u4",
    "i": "<i4",
    "H": "<u2",
    "h": "<i2",
    "B": "u1",
    "b": "i1",
}
_STRUCT_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")


@dataclass(frozen=True)
class _Field:
    name: str
    offset: int  # in the payload [bytes]
    size: int  # [bytes]
    dtype: np.dtype[Any]  # of one element: little-endian, or bytes ``S<n>`` for a char[] field
    count: int  # elements of an array field, 0 for a scalar (or a char[] field)


@dataclass(frozen=True)
class _Type:
    code: int
    msgid: int
    name: str
    crc_extra: int
    size: int  # the full payload [bytes]
    fields: tuple[_Field, ...] | None  # pymavlink's order; None: a wire format not understood


@dataclass(frozen=True)
class _Dialect:
    types: tuple[_Type, ...]
    by_name: dict[str, _Type]
    blocks: NDArray[np.int16]  # (65536,) msgid >> 8 -> row of ``codes`` or -1
    codes: NDArray[np.int16]  # (rows, 256) msgid & 0xFF -> dialect index or -1
    extras: NDArray[np.int64]  # (types,) crc_extra by dialect index


def _layout(cls: Any) -> tuple[_Field, ...] | None:
    """Where each field of a message is in its payload, from the struct format pymavlink
    unpacks it with: little-endian, packed, fields in wire order (largest type first)."""
    fmt: str = cls.unpacker.format
    tokens = _STRUCT_TOKEN.findall(fmt[1:])
    if fmt[0] != "<" or len(tokens) != len(cls.ordered_fieldnames):
        return None
    fields: dict[str, _Field] = {}
    offset = 0
    for name, (count, kind) in zip(cls.ordered_fieldnames, tokens, strict=True):
        n = int(count) if count else 1
        if kind == "s":
            fields[name] = _Field(name, offset, n, np.dtype(f"S{n}"), 0)
        elif kind in _NUMPY_OF_STRUCT:
            base = np.dtype(_NUMPY_OF_STRUCT[kind])
            fields[name] = _Field(name, offset, n * base.itemsize, base, n if count else 0)
        else:
            return None
        offset += fields[name].size
    if offset != cls.unpacker.size:
        return None
    return tuple(fields[name] for name in cls.fieldnames)


@cache
def _dialect() -> _Dialect:
    types: list[_Type] = []
    blocks = np.full(1 << 16, -1, np.int16)
    rows: list[NDArray[np.int16]] = []
    for code, (msgid, cls) in enumerate(sorted(mav.mavlink_map.items())):
        types.append(_Type(code, msgid, cls.msgname, cls.crc_extra, cls.unpacker.size, _layout(cls)))
        if blocks[msgid >> 8] < 0:
            blocks[msgid >> 8] = len(rows)
            rows.append(np.full(256, -1, np.int16))
        rows[blocks[msgid >> 8]][msgid & 0xFF] = code
    extras = np.array([t.crc_extra for t in types], np.int64)
    return _Dialect(tuple(types), {t.name: t for t in types}, blocks, np.stack(rows), extras)


# --- the public side ---------------------------------------------------------------------


@dataclass
class TlogStats:
    """What the reading found in a file, good and bad."""

    path: str
    bytes: int  # the file's size
    records: int  # packets accepted: whole, a right CRC and an id the dialect knows
    bad_crc: int  # packets whose CRC was wrong (skipped)
    unknown_ids: dict[int, int]  # msgid -> count of packets of ids the dialect does not know (skipped)
    skipped_bytes: int  # bytes skipped to find the next record after garbage or corruption
    truncated_bytes: int  # an incomplete record at the end of the file
    clock_back: int  # records stamped more than 1 ms earlier than the record before them
    signed: int  # accepted packets with a MAVLink 2 signature (not checked: no key)
    mavlink1: int  # accepted MAVLink 1 packets
    first_us: int | None  # the first accepted record's time stamp [us since the unix epoch]
    last_us: int | None  # the last accepted record's time stamp [us since the unix epoch]

    def problems(self) -> list[str]:
        """One line for each kind of trouble found, empty for a clean log."""
        out: list[str] = []
        if self.bad_crc:
            out.append(f"{_plural(self.bad_crc, 'packet')} with a bad CRC")
        if self.unknown_ids:
            ids = ", ".join(f"{i} (x{n})" for i, n in sorted(self.unknown_ids.items()))
            count = sum(self.unknown_ids.values())
            out.append(f"{_plural(count, 'packet')} of ids the ardupilotmega dialect does not know: {ids}")
        if self.skipped_bytes:
            out.append(f"{_plural(self.skipped_bytes, 'byte')} of garbage skipped")
        if self.truncated_bytes:
            out.append(
                f"an incomplete last record ({_plural(self.truncated_bytes, 'byte')}): the log was cut"
            )
        if self.clock_back:
            out.append(f"{_plural(self.clock_back, 'record')} stamped earlier than the record before")
        return out


def _plural(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"


@dataclass
class Columns:
    """Every accepted message of one type, as columns: row ``i`` is the ``i``-th such message
    in the file. The field columns of one type are views of one buffer."""

    name: str  # e.g. "LOCAL_POSITION_NED"
    t_us: NDArray[np.int64]  # (m,) the record's time stamp [us since the unix epoch]
    sysid: NDArray[np.uint8]  # (m,) the sender's system id
    compid: NDArray[np.uint8]  # (m,) the sender's component id
    index: NDArray[np.int64]  # (m,) the record's position among all accepted records (file order)
    # pymavlink's field name -> (m,) array, (m, k) for a k-element array field, in the
    # field's MAVLink type (float32, uint16, ...); char[] fields as numpy bytes ``S<k>`` cut at
    # the first NUL, as pymavlink cuts its str fields (``.decode("ascii", "replace")`` gives
    # pymavlink's value). Units are MAVLink's, as the message definition states.
    fields: dict[str, np.ndarray[Any, Any]]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])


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


@dataclass
class Tlog:
    """A read log: its statistics, the asked-for message types as columns, and a count of
    every accepted message by sender and type."""

    stats: TlogStats
    columns: dict[str, Columns]  # message name -> its columns, for the types asked for that occur
    counts: dict[tuple[int, int, str], int]  # (sysid, compid, message name) -> accepted messages
    _records: _Records = field(repr=False, compare=False)

    @property
    def t_us(self) -> NDArray[np.int64]:
        """(n,) every accepted record's time stamp, in file order [us since the unix epoch]."""
        return self._records.t_us

    def packets(self) -> Iterator[tuple[int, bytes]]:
        """(time stamp [us since the unix epoch], the packet's bytes as they were on the wire,
        signature included) of every accepted packet, in file order: what playback sends."""
        data = self._records.data
        start, length = self._records.packets()
        for t, a, n in zip(self._records.t_us.tolist(), start.tolist(), length.tolist(), strict=True):
            yield t, data[a : a + n]


def _load(path: Path) -> bytes:
    """The whole file, once its first bytes show it is a tlog."""
    try:
        with open(path, "rb") as f:
            why = _not_a_tlog(f.read(_SNIFF_READ))
            if why is None:
                f.seek(0)
                return f.read()
    except OSError as exc:
        raise QuadlinkError(f"{path}: cannot read the log: {exc.strerror or exc}") from None
    raise QuadlinkError(f"{path}: not a MAVLink telemetry log (.tlog): {why}")


def _not_a_tlog(data: bytes) -> str | None:
    """Why ``data`` is not a tlog, or None when a good record starts in its first 64 KiB."""
    if not data:
        return "the file is empty"
    d = _dialect()
    buf = np.frombuffer(data, np.uint8)
    if _first_record(buf, SNIFF_BYTES, d.blocks, d.codes, d.extras, _CRC_TABLES) >= 0:
        return None
    within = "its" if len(data) <= SNIFF_BYTES else "its first"
    return (
        f"no MAVLink packet with a valid CRC after an 8-byte time stamp in {within} "
        f"{min(len(data), SNIFF_BYTES)} bytes"
    )


def looks_like_tlog(path: str | Path) -> bool:
    """Whether ``path`` starts like a telemetry log: a good record in its first 64 KiB (only
    those are read). False for a file that cannot be read."""
    try:
        with open(path, "rb") as f:
            head = f.read(_SNIFF_READ)
    except OSError:
        return False
    return _not_a_tlog(head) is None


def _wanted(messages: Iterable[str] | None) -> list[_Type]:
    d = _dialect()
    if messages is None:
        return [t for t in d.types if t.fields is not None]
    out = []
    for name in messages:
        t = d.by_name.get(name.upper())
        if t is None:
            raise QuadlinkError(f"{name!r} is not a message of the ardupilotmega MAVLink dialect")
        if t.fields is not None:
            out.append(t)
    return out


def read_tlog(path: str | Path, messages: Iterable[str] | None = None) -> Tlog:
    """Read a telemetry log: the ``messages`` types (every type the dialect can decode if
    None) as ``Columns``, plus counts and statistics of everything in it.

    Raises QuadlinkError if the file cannot be read or is not a tlog; a tlog with bad data
    in it reads, its problems counted in ``Tlog.stats``."""
    path = Path(path)
    want = {t.code for t in _wanted(messages)}
    data = _load(path)
    d = _dialect()
    buf = np.frombuffer(data, np.uint8)
    off, t_us, code, plen, flags, sysid, compid, counters, unknown = _scan(
        buf, d.blocks, d.codes, d.extras, _CRC_TABLES
    )
    records = _Records(data, off, plen, flags, t_us)
    order, starts = _group(code, len(d.types))
    counts: dict[tuple[int, int, str], int] = {}
    columns: dict[str, Columns] = {}
    for t in d.types:
        rows = order[starts[t.code] : starts[t.code + 1]]
        if rows.shape[0] == 0:
            continue
        _count(counts, t.name, sysid[rows], compid[rows])
        if t.code in want:
            fields = _decode(t, buf, records.payload(rows), plen[rows])
            columns[t.name] = Columns(t.name, t_us[rows], sysid[rows], compid[rows], rows, fields)
    return Tlog(_stats(path, len(data), t_us, counters, unknown), columns, counts, records)


def _stats(
    path: Path, size: int, t_us: NDArray[np.int64], counters: NDArray[np.int64], unknown: NDArray[np.int32]
) -> TlogStats:
    ids, n_ids = np.unique(unknown, return_counts=True)
    return TlogStats(
        path=str(path),
        bytes=size,
        records=int(t_us.shape[0]),
        bad_crc=int(counters[_BAD_CRC]),
        unknown_ids={int(i): int(n) for i, n in zip(ids, n_ids, strict=True)},
        skipped_bytes=int(counters[_SKIPPED]),
        truncated_bytes=int(counters[_TRUNCATED]),
        clock_back=int(counters[_CLOCK_BACK]),
        signed=int(counters[_SIGNED]),
        mavlink1=int(counters[_MAVLINK1]),
        first_us=int(t_us[0]) if t_us.shape[0] else None,
        last_us=int(t_us[-1]) if t_us.shape[0] else None,
    )


def _count(
    counts: dict[tuple[int, int, str], int], name: str, sysid: NDArray[np.uint8], compid: NDArray[np.uint8]
) -> None:
    per_source = np.bincount((sysid.astype(np.int64) << 8) | compid, minlength=1 << 16)
    for key in np.flatnonzero(per_source).tolist():
        counts[(key >> 8, key & 0xFF, name)] = int(per_source[key])


def _decode(
    t: _Type, buf: NDArray[np.uint8], payload: NDArray[np.int64], plen: NDArray[np.uint8]
) -> dict[str, np.ndarray[Any, Any]]:
    """The messages of one type, each field a column (views of one buffer)."""
    assert t.fields is not None
    m = payload.shape[0]
    layout = np.zeros((len(t.fields), 4), np.int64)
    total = 0
    for i, f in enumerate(t.fields):
        layout[i] = f.offset, f.size, total, f.dtype.kind == "S"
        total += -(-m * f.size // 8) * 8  # blocks 8-byte aligned, for the 8-byte types
    raw = _gather(buf, payload, plen, t.size, layout, total)
    out: dict[str, np.ndarray[Any, Any]] = {}
    for f, at in zip(t.fields, layout[:, 2].tolist(), strict=True):
        column = raw[at : at + m * f.size].view(f.dtype)
        out[f.name] = column.reshape(m, f.count) if f.count else column
    return out
