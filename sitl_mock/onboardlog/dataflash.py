"""ArduPilot's dataflash log format (``.bin``), written."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

from .logfile import LogFile

_DF_HEAD = b"\xa3\x95"
_DF_FMT_TYPE = 128
# Format characters (ArduPilot's AP_Logger): struct code and the scale from the value a reader
# gets back (degrees, metres, ...) to the stored integer.
_DF_TYPES: dict[str, tuple[str, float | None]] = {
    "b": ("b", None),
    "B": ("B", None),
    "h": ("h", None),
    "H": ("H", None),
    "i": ("i", None),
    "I": ("I", None),
    "q": ("q", None),
    "Q": ("Q", None),
    "f": ("f", None),
    "d": ("d", None),
    "n": ("4s", None),
    "N": ("16s", None),
    "Z": ("64s", None),
    "c": ("h", 100.0),  # centi-units
    "C": ("H", 100.0),
    "e": ("i", 100.0),
    "E": ("I", 100.0),
    "L": ("i", 1e7),  # latitude / longitude, 1e-7 degrees
    "M": ("B", None),  # flight mode number
}


_INT_RANGE = {
    c: (-(1 << (8 * n - 1)), (1 << (8 * n - 1)) - 1) for c, n in zip("bhiq", (1, 2, 4, 8), strict=True)
}
_INT_RANGE.update({c: (0, (1 << (8 * n)) - 1) for c, n in zip("BHIQ", (1, 2, 4, 8), strict=True)})


def _df_int(value: float, code: str) -> int:
    """A value rounded into an integer field, clamped to what it holds (NaN: 0): a runaway
    vehicle's numbers must not stop the simulation."""
    if not math.isfinite(value):
        return 0
    lo, hi = _INT_RANGE[code]
    return min(max(round(value), lo), hi)


@dataclass(frozen=True)
class _DfMessage:
    type_id: int
    layout: struct.Struct
    formats: str


class DataflashWriter:
    """An ArduPilot dataflash log (``.bin``): FMT records (FMT's own first), then records of
    ``0xA3 0x95 type`` and the packed fields. ``messages`` maps each name to (type id,
    format characters, comma-separated column names)."""

    def __init__(self, path: Path, messages: dict[str, tuple[int, str, str]]) -> None:
        self.file = LogFile(path)
        self._messages: dict[str, _DfMessage] = {}
        self._define("FMT", _DF_FMT_TYPE, "BBnNZ", "Type,Length,Name,Format,Columns")
        for name, (type_id, formats, columns) in messages.items():
            self._define(name, type_id, formats, columns)

    def _define(self, name: str, type_id: int, formats: str, columns: str) -> None:
        layout = struct.Struct("<" + "".join(_DF_TYPES[c][0] for c in formats))
        self._messages[name] = _DfMessage(type_id, layout, formats)
        self.write("FMT", type_id, 3 + layout.size, name, formats, columns)

    def write(self, name: str, *values: float | int | str) -> None:
        """One record; values in column order and in the units a reader gets back (degrees,
        not centidegrees; degrees of latitude, not 1e-7): scaled into the stored integers here."""
        m = self._messages[name]
        packed: list[float | int | bytes] = []
        for c, v in zip(m.formats, values, strict=True):
            code, scale = _DF_TYPES[c]
            if isinstance(v, str):
                packed.append(v.encode()[: struct.calcsize(code)])
            elif code in _INT_RANGE:
                packed.append(_df_int(float(v) * (scale or 1.0), code))
            else:
                packed.append(float(v))
        self.file.add(_DF_HEAD + bytes([m.type_id]) + m.layout.pack(*packed))
