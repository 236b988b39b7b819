"""PX4's ULog format ("ULog File Format", version 1), written."""

from __future__ import annotations

import struct
from pathlib import Path

from .logfile import LogFile

_ULOG_MAGIC = b"ULog\x01\x12\x35"
_ULOG_VERSION = 1
_ULOG_TYPES = {
    "int8_t": "b",
    "uint8_t": "B",
    "int16_t": "h",
    "uint16_t": "H",
    "int32_t": "i",
    "uint32_t": "I",
    "int64_t": "q",
    "uint64_t": "Q",
    "float": "f",
    "double": "d",
    "bool": "?",
    "char": "c",
}


def _ulog_field_struct(kind: str) -> str:
    """'float[4]' -> '4f'."""
    base, _, count = kind.partition("[")
    return f"{count.rstrip(']')}{_ULOG_TYPES[base]}" if count else _ULOG_TYPES[base]


def _ulog_message(kind: str, payload: bytes) -> bytes:
    """One ULog message: uint16 payload size, uint8 type ('F', 'I', 'D', ...), the payload."""
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog_key_value(key: str, value: str | int | float, int_type: str = "int32_t") -> bytes:
    """The payload of an INFO or PARAMETER message: uint8 key length, 'type name', value."""
    if isinstance(value, str):
        raw = value.encode()
        typed, data = f"char[{len(raw)}] {key}", raw
    elif isinstance(value, int):
        typed, data = f"{int_type} {key}", struct.pack("<" + _ULOG_TYPES[int_type], value)
    else:
        typed, data = f"float {key}", struct.pack("<f", value)
    return bytes([len(typed)]) + typed.encode() + data


class ULogWriter:
    """A ULog file (PX4's "ULog File Format", version 1): the header, the definitions (flag
    bits, formats, info, parameters), the subscriptions, then DATA and LOGGING messages.

    ``topics`` maps each topic to its fields, ``(type, name)`` in C types as the format
    messages spell them ("uint64_t", "float[4]", "bool"); the first field is ``timestamp``.
    Each topic is logged once (multi id 0), its message id its place in ``topics``."""

    def __init__(
        self,
        path: Path,
        t_us: int,
        topics: dict[str, list[tuple[str, str]]],
        info: dict[str, str | int],
        params: dict[str, int | float],
    ) -> None:
        self.file = LogFile(path)
        out = bytearray(_ULOG_MAGIC + bytes([_ULOG_VERSION]) + struct.pack("<Q", t_us))
        out += _ulog_message("B", bytes(40))  # no compat/incompat flags, nothing appended
        for name, fields in topics.items():
            out += _ulog_message("F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode())
        for key, value in info.items():  # integers: ver_sw_release and the like, unsigned
            out += _ulog_message("I", _ulog_key_value(key, value, "uint32_t"))
        for key, param in params.items():
            out += _ulog_message("P", _ulog_key_value(key, param))
        self._topics: dict[str, tuple[int, struct.Struct]] = {}
        for msg_id, (name, fields) in enumerate(topics.items()):
            out += _ulog_message("A", struct.pack("<BH", 0, msg_id) + name.encode())
            layout = "<" + "".join(_ulog_field_struct(t) for t, _ in fields)
            self._topics[name] = (msg_id, struct.Struct(layout))
        self.file.add(bytes(out))

    def data(self, topic: str, *values: float | int | bool) -> None:
        """A DATA message; ``values`` in field order, arrays flattened, timestamp first [us]."""
        msg_id, layout = self._topics[topic]
        self.file.add(_ulog_message("D", struct.pack("<H", msg_id) + layout.pack(*values)))

    def text(self, t_us: int, severity: int, text: str) -> None:
        """A LOGGING message; ``severity`` as MAVLink's (0 emergency .. 7 debug), which PX4
        writes as the ASCII digit of the same Linux log level."""
        level = ord("0") + min(max(int(severity), 0), 7)
        self.file.add(_ulog_message("L", struct.pack("<BQ", level, t_us) + text.encode()))

    def param(self, key: str, value: int | float) -> None:
        """A changed parameter (a PARAMETER message in the data section)."""
        self.file.add(_ulog_message("P", _ulog_key_value(key, value)))
