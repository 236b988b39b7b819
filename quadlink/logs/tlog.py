"""Read a MAVLink telemetry log (``.tlog``) fast, and whatever state it is in.

A ``.tlog`` is a sequence of records: the 8-byte big-endian microsecond unix time, then one
MAVLink 1 or 2 packet. quadlink (``flightlog.TlogWriter``), MAVProxy, QGroundControl and
pymavlink all write it. A compiled kernel walks the whole file once for the framing and the
CRC (``tlog_frames``); then each wanted message type is decoded at once, every field of every
message of the type gathered into a column of its own (the layout of the fields comes from the
struct format pymavlink itself decodes the message with). A 30-minute log of a seven-vehicle
formation (200 MB, 2.6 million messages) reads in about a second, where pymavlink's
mavlogdump.py takes three minutes (benchmarks/bench_replay.py).

Bad data never stops the reading: a truncated last record, a packet with a bad CRC, an id the
dialect does not know, garbage in the middle, a clock that jumps back are each counted in
``TlogStats`` and the reading goes on at the next record.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from ..errors import QuadlinkError
from .tlog_frames import (
    _BAD_CRC,
    _CLOCK_BACK,
    _CRC_TABLES,
    _MAVLINK1,
    _SIGNED,
    _SKIPPED,
    _TRUNCATED,
    _first_record,
    _gather,
    _group,
    _Records,
    _scan,
)

SNIFF_BYTES = 64 * 1024  # a tlog has a whole record this early, or it is not a tlog
_SNIFF_READ = SNIFF_BYTES + 600  # whole: two records that start late in the window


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
