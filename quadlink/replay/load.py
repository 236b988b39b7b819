"""Reading the logs given to ``quadlink replay``, whatever their format, into one FlightLog.

A ``.tlog`` holds any number of vehicles; a PX4 ULog or an ArduPilot dataflash log holds one.
Several files are read together into one flight: vehicles keep their system ids, and one
whose id is taken already (two ULogs from vehicles that both say MAV_SYS_ID 1) gets the next
free one, with a note.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from quadlink.logs.flightlog import FlightLog

from ..errors import QuadlinkError

_ULOG_MAGIC = b"ULog\x01\x12\x35"
_DATAFLASH_MAGIC = b"\xa3\x95"


def log_format(path: Path) -> str:
    """ "tlog", "ulog" or "dataflash", from the file's first bytes (its name may lie)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise QuadlinkError(f"{path}: cannot read the log: {exc.strerror or exc}") from None
    if not head:
        raise QuadlinkError(f"{path}: the file is empty, not a flight log")
    if head.startswith(_ULOG_MAGIC):
        return "ulog"
    if head.startswith(_DATAFLASH_MAGIC):
        return "dataflash"
    return "tlog"  # a .tlog has no magic: its reader says whether it is one


def read_one(path: Path) -> FlightLog:
    kind = log_format(path)
    if kind == "ulog":
        from quadlink.logs.ulog import read_ulog

        return read_ulog(path)
    if kind == "dataflash":
        from quadlink.logs.dataflash import read_dataflash

        return read_dataflash(path)
    from quadlink.logs.tlog_flight import read_flight_tlog

    return read_flight_tlog(path)


def read_logs(paths: Sequence[str | Path]) -> FlightLog:
    if not paths:
        raise QuadlinkError("replay: expected at least one log file")
    logs = [read_one(Path(p)) for p in paths]
    if len(logs) == 1:
        return logs[0]
    merged = FlightLog([], "+".join(sorted({g.format for g in logs})), {})
    if any(g.format != "tlog" for g in logs):
        # Not yet related through GPS time: right for a simulated fleet (one clock), not for
        # real vehicles booted apart, whose files need a shared clock this reader lacks.
        merged.problems.append(
            f"{len(logs)} files read as one flight: their vehicles' boot clocks are taken as one clock"
        )
    for g in logs:
        merged.paths += g.paths
        merged.problems += [f"{g.paths[0]}: {p}" for p in g.problems]
        for sysid, v in g.vehicles.items():
            new = sysid
            while new in merged.vehicles:
                new += 1
            if new != sysid:
                merged.problems.append(f"{g.paths[0]}: system id {sysid} is taken: read as {new}")
                v.sysid = new
            merged.vehicles[new] = v
        if g.quadlink is not None and merged.quadlink is None:
            merged.quadlink = g.quadlink
        for k, x in g.stats.items():
            merged.stats[k] = merged.stats.get(k, 0) + x
    return merged
