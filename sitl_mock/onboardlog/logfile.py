"""The output file of an onboard log."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import BinaryIO


class LogFile:
    """An unbuffered output file that gathers one tick's records and never raises into the
    simulation: a failed write (full disk) is reported once and the log stops there."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BinaryIO | None = open(path, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        self._pending = bytearray()

    def add(self, data: bytes) -> None:
        if self._file is not None:
            self._pending += data

    def flush(self) -> None:
        if self._file is None or not self._pending:
            return
        try:
            self._file.write(self._pending)
        except OSError as exc:
            print(f"sitl-mock: warning: cannot write the onboard log {self.path}: {exc}", file=sys.stderr)
            self._file.close()
            self._file = None
        self._pending.clear()

    def close(self) -> None:
        self.flush()
        if self._file is not None:
            self._file.close()
            self._file = None
