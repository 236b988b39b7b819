"""The flight log: a standard ``.tlog`` (each MAVLink packet preceded by the 8-byte big-endian
microsecond wall-clock time it was sent or received), written record by record.

Every record is flushed to the operating system as it is written, so a run that is killed
(kill -9, a crash, a power cut of the process) leaves a log that is readable up to its last
whole record. Writing never raises into the control loop: a full disk is reported once and
the loop keeps flying.
"""

from __future__ import annotations

import struct
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append MAVLink packets to ``path`` with their receive/send time."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: BinaryIO | None = open(self.path, "ab", buffering=0)  # noqa: SIM115 - closed in close()
        self.records = 0
        self.bytes = 0
        self._failed = False

    def write(self, packet: bytes | bytearray, t_unix_s: float | None = None) -> None:
        if self._file is None:
            return
        usec = int((time.time() if t_unix_s is None else t_unix_s) * 1e6)
        record = _STAMP.pack(usec) + bytes(packet)
        try:
            self._file.write(record)  # unbuffered: one write(2) per record
        except OSError as exc:
            if not self._failed:
                self._failed = True
                print(f"quadlink: warning: cannot write the flight log {self.path}: {exc}", file=sys.stderr)
            return
        self.records += 1
        self.bytes += len(record)

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            finally:
                self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
