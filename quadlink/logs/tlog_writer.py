"""The flight log: a standard ``.tlog`` (each MAVLink packet preceded by the 8-byte big-endian
microsecond wall-clock time it was sent or received), written record by record.

Every record reaches the operating system as it is written (or, in the flight loop, at the
end of the loop's pass, a few milliseconds later), so a run that is killed (kill -9, a
crash) leaves a log that is readable up to its last whole record. Writing never raises into
the control loop: a full disk is reported once and the loop keeps flying.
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
        self._pending = bytearray()
        self._held = False

    def write(self, packet: bytes | bytearray, t_unix_s: float | None = None) -> None:
        """Append one record; with ``hold()`` in effect it waits for ``flush()``."""
        if self._file is None:
            return
        usec = int((time.time() if t_unix_s is None else t_unix_s) * 1e6)
        self._pending += _STAMP.pack(usec)
        self._pending += packet
        self.records += 1
        self.bytes += 8 + len(packet)
        if not self._held:
            self.flush()

    def hold(self) -> None:
        """Gather records until the next ``flush()``: the flight loop flushes once per pass
        of its loop (every few milliseconds), one write(2) instead of one per record."""
        self._held = True

    def flush(self) -> None:
        if self._file is None or not self._pending:
            return
        try:
            self._file.write(self._pending)  # unbuffered file: straight to the OS
        except OSError as exc:
            if not self._failed:
                self._failed = True
                print(f"quadlink: warning: cannot write the flight log {self.path}: {exc}", file=sys.stderr)
        self._pending.clear()

    def close(self) -> None:
        if self._file is not None:
            self.flush()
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
