"""The flight's links: draining every vehicle's socket without blocking, waiting on
conditions while the per-telemetry work goes on (``serve``, the flight loop's pass, after every
pump), and the log-only messages (the controller's signals and events) written into the same
``.tlog`` as the traffic."""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from typing import Any

from quadlink.logs.tlog_writer import TlogWriter
from quadlink.mavlink.link import SOURCE_COMPONENT, SOURCE_SYSTEM

from ..errors import FlightError
from ..mavlink import mav
from ..mavlink.codec import LogEncoder
from .vehicle import FlightVehicle

Log = Callable[[str], None]
ALIVE_STEP_S = 0.1  # the most one pass of the loop counts for on the link-loss clock


class FlightIO:
    def __init__(
        self,
        vehicles: list[FlightVehicle],
        tlog: TlogWriter,
        log: Log,
        serve: Callable[[], None] | None = None,
    ) -> None:
        """serve: the work of one pass of the flight loop, done after every pump of a wait."""
        self.vehicles = vehicles
        self.serve = serve or (lambda: None)
        self.tlog = tlog
        tlog.hold()
        self.log = log
        # Our own messages for the log only (never sent): signals, events, the vehicle table.
        self._log_encoder = LogEncoder(SOURCE_SYSTEM, SOURCE_COMPONENT)
        self.stop_requested = False
        self.last_rx_wall = time.monotonic()
        # Wall time this loop has been running, less its own stalls (a pass never counts for
        # more than ALIVE_STEP_S): a link is judged lost on this clock, so that a stall of ours
        # (a GC, a busy machine) is not taken for every vehicle going silent.
        self.alive_s = 0.0
        self._last_pass = time.monotonic()

    def log_message(self, msg: Any) -> None:
        self.tlog.write(self._log_encoder.pack(msg))

    def log_text(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.tlog.write(self._log_encoder.statustext(text, severity))

    def pump(self, timeout_s: float) -> int:
        """Wait up to timeout_s for traffic, then drain every link; returns messages read."""
        self.tlog.flush()  # what the last pass logged reaches the OS before we wait
        fds = {v.session.link.fileno(): v for v in self.vehicles}
        try:
            readable, _, _ = select.select(list(fds), [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            readable = list(fds)
        count = 0
        wall = time.monotonic()
        self.alive_s += min(max(wall - self._last_pass, 0.0), ALIVE_STEP_S)
        self._last_pass = wall
        for fd in readable:
            v = fds[fd]
            for m in v.session.link.recv():
                v.session.handle(m, wall)
                count += 1
            if v.session.new_position:
                v.rx_alive_s = self.alive_s
        if count:
            self.last_rx_wall = wall
        for v in self.vehicles:
            v.session.poll(wall)
        return count

    def wait_for(self, what: str, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.002) -> None:
        """Pump (and serve) until done() or the timeout, which raises FlightError(what)."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.stop_requested:
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise FlightError(what)
            self.pump(poll_s)
            self.serve()
