"""Send a log's packets onto a MAVLink link with the timing they were logged with.

The packets go out as they are (same bytes, signatures included), spaced as their time
stamps say, divided by ``speed``. The schedule is kept against ``time.monotonic`` from the
start, so a slow send or a late wake-up does not add up over a long log. A log's clock that
jumps back plays on at once; a long gap (two sessions appended to one file, a clock jump
forward) plays as ``max_gap_s``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import QuadlinkError
from ..mavlink.link import open_raw

SOURCE_SYSTEM = 255  # a ground station's: the link's own heartbeats, were any sent, are not a vehicle's
PROGRESS_EVERY_S = 0.1  # at most ~10 progress calls a second
_NAP_S = 0.1  # longest single sleep: stop() is asked at least this often
_EARLY_S = 0.0002  # a packet due this soon goes now: a sleep that short costs more than it keeps
_URL_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "serial:", "/dev/", "COM")


@dataclass
class PlaybackStats:
    packets: int  # packets sent
    seconds: float  # wall-clock time from the first packet to the end [s]
    skipped: int  # packets not sent: from a system id left out, or not MAVLink


def sysid_of(packet: bytes) -> int | None:
    """The sending system id of a raw MAVLink 1 or 2 packet, None if it is not one."""
    if len(packet) >= 8 and packet[0] == 0xFD:
        return packet[5]
    if len(packet) >= 6 and packet[0] == 0xFE:
        return packet[3]
    return None


def span_s(t_us: Iterable[int], max_gap_s: float = 10.0) -> float:
    """How long ``play`` takes for packets with these time stamps at speed 1 [s]: the sum
    of their forward steps, each at most ``max_gap_s``. For ``play``'s progress total."""
    total = 0
    prev: int | None = None
    cap = int(max_gap_s * 1e6)
    for t in t_us:
        if prev is not None:
            total += min(max(t - prev, 0), cap)
        prev = t
    return total / 1e6


def play(
    packets: Iterable[tuple[int, bytes]],
    url: str,
    *,
    speed: float = 1.0,
    sysids: set[int] | None = None,
    exclude_sysids: set[int] | None = None,
    progress: Callable[[float, float], None] | None = None,
    stop: Callable[[], bool] | None = None,
    total_s: float | None = None,
    max_gap_s: float = 10.0,
) -> PlaybackStats:
    """Send ``(time stamp [us], packet bytes)`` pairs onto the pymavlink URL ``url``
    (``udpout:HOST:PORT``, ``tcp:HOST:PORT``, a serial device...), in their order, spaced
    as logged over ``speed``.

    Only packets from ``sysids`` are sent if it is given, and none from ``exclude_sysids``
    (the ground station's own packets in a log, say); the others still keep time.
    ``progress(done_s, total_s)`` (log time played and the whole, speed 1 [s]) is called at
    most ~10 times a second and once at the end; ``total_s`` is worked out from ``packets``
    when they are a sequence and it is not given (pass it for a long log read as an
    iterator, e.g. ``span_s(tlog.t_us)``; else the iterator is gathered into a list first).
    ``stop()`` returning True ends the playback early. The link is closed on every way out,
    Ctrl-C included (which is left to the caller)."""
    if not (math.isfinite(speed) and speed > 0):
        raise QuadlinkError(f"playback speed must be a positive number, not {speed}")
    if not (math.isfinite(max_gap_s) and max_gap_s >= 0):
        raise QuadlinkError(f"playback max_gap_s must be a number >= 0, not {max_gap_s}")
    if progress is not None and total_s is None:
        if not isinstance(packets, Sequence):
            packets = list(packets)
        total_s = span_s((t for t, _ in packets), max_gap_s)
    conn = _open(url)
    try:
        keep = _keep(sysids, exclude_sysids)
        return _send(conn, url, packets, speed, keep, progress, total_s or 0.0, stop, max_gap_s)
    finally:
        with contextlib.suppress(OSError):
            conn.close()


def _keep(sysids: set[int] | None, exclude: set[int] | None) -> Callable[[bytes], bool]:
    def keep(packet: bytes) -> bool:
        s = sysid_of(packet)
        return s is not None and (sysids is None or s in sysids) and (exclude is None or s not in exclude)

    return keep


def _open(url: str) -> Any:
    if not url.startswith(_URL_PREFIXES):
        raise QuadlinkError(
            f"{url}: expected udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or a serial device"
        )
    return open_raw(url, SOURCE_SYSTEM)


def _send(
    conn: Any,
    url: str,
    packets: Iterable[tuple[int, bytes]],
    speed: float,
    keep: Callable[[bytes], bool],
    progress: Callable[[float, float], None] | None,
    total_s: float,
    stop: Callable[[], bool] | None,
    max_gap_s: float,
) -> PlaybackStats:
    sent = skipped = 0
    cap_us = int(max_gap_s * 1e6)
    log_us = 0  # log time played so far, gaps capped [us]: integers, so no drift from rounding
    prev: int | None = None
    start = time.monotonic()
    last_progress = -math.inf
    for t_us, packet in packets:
        if prev is not None:
            log_us += min(max(t_us - prev, 0), cap_us)
        prev = t_us
        if not keep(packet):
            skipped += 1
            continue
        if not _wait_until(start + log_us / 1e6 / speed, stop):
            break
        try:
            conn.write(packet)
        except OSError as exc:
            raise QuadlinkError(f"{url}: cannot send: {exc.strerror or exc}") from None
        sent += 1
        if progress is not None and time.monotonic() - last_progress >= PROGRESS_EVERY_S:
            last_progress = time.monotonic()
            progress(log_us / 1e6, total_s)
    if progress is not None:
        progress(log_us / 1e6, total_s)
    return PlaybackStats(packets=sent, seconds=time.monotonic() - start, skipped=skipped)


def _wait_until(due: float, stop: Callable[[], bool] | None) -> bool:
    """Sleep until ``due`` (time.monotonic) in naps short enough to see ``stop`` soon;
    False if it asked to stop."""
    while True:
        if stop is not None and stop():
            return False
        left = due - time.monotonic()
        if left <= _EARLY_S:
            return True
        time.sleep(min(left, _NAP_S))
