"""The fleet's clock: ticks paced to the wall clock times ``speedup`` (``run``, ``_pace``), or
in lockstep to the clients' answers: which vehicles are engaged, the answers that release a
period (a setpoint echoing the newest position stamp a vehicle has been given), and the
wall-clock timeout that stops waiting for a silent one. The links are read here.

``FleetClock`` is a part of ``fleet.Fleet``: the names annotated below are the fleet's state it
reads and keeps.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable

from .autopilot import setpoint_from_attitude_target
from .config import FleetConfig
from .links import TcpServerLink, UdpLink
from .vehiclelink import VehicleLink

ENGAGE_WINDOW_MS = 2000  # lockstep: answers this stale still engage a vehicle


class FleetClock:
    """When ticks happen; ``tick`` itself is the fleet's."""

    cfg: FleetConfig
    log: Callable[[str], None]
    t: float
    ticks: int
    lockstep_every: int
    links: list[VehicleLink]
    behind_reported: float
    lockstep_timeouts: int
    _anchor: tuple[float, float]
    _by_link: dict[int, VehicleLink]

    def tick(self) -> None:
        """One telemetry tick (``fleet.Fleet.tick``)."""
        raise NotImplementedError

    def run(self, should_stop: Callable[[], bool], duration_s: float | None = None) -> None:
        self._anchor = (time.perf_counter(), self.t)
        while not should_stop() and (duration_s is None or self.t < duration_s):
            boundary = self.ticks % self.lockstep_every == 0
            if self.cfg.lockstep and boundary and any(v.engaged for v in self.links):
                self._await_answers(should_stop)
                self._anchor = (time.perf_counter(), self.t)
            self.tick()
            if not (self.cfg.lockstep and any(v.engaged for v in self.links)):
                self._pace()

    def _pace(self) -> None:
        wall0, t0 = self._anchor
        target = wall0 + (self.t - t0) / self.cfg.speedup
        polled = False
        while True:
            now = time.perf_counter()
            if now >= target:
                break
            self._poll(min(target - now, 0.005))
            polled = True
        if not polled:
            # Behind real time there is no time left to wait in, but the links are read nowhere
            # else (a lockstep fleet's, until it is engaged): without this, nobody is heard (a
            # loaded machine left every client's first commands unanswered, lockstep or not).
            self._poll(0.0)
        behind = time.perf_counter() - target
        if behind > 0.1:
            if time.perf_counter() - self.behind_reported > 5.0:
                self.behind_reported = time.perf_counter()
                self.log(
                    f"sitl-mock: falling behind: simulated time runs slower than {self.cfg.speedup:g}x "
                    f"real time (t = {self.t:.1f} s, {behind:.2f} s behind)"
                )
            # Start again from here rather than catch up in a burst clients would choke on.
            self._anchor = (time.perf_counter(), self.t)

    def _await_answers(self, should_stop: Callable[[], bool]) -> None:
        """Lockstep: read the links until every engaged vehicle has an answer to the newest
        telemetry it released. Everything read here is applied at this boundary."""
        deadline = time.perf_counter() + self.cfg.lockstep_timeout_s
        while not should_stop():
            self._poll(0.0)
            waiting = [v for v in self.links if v.engaged and v.answered_ms < v.released_stamp_ms]
            if not waiting:
                return
            if time.perf_counter() > deadline:
                self.lockstep_timeouts += 1
                names = ", ".join(str(v.sysid - 1) for v in waiting)
                self.log(
                    f"sitl-mock: lockstep: no setpoint answering t = {waiting[0].released_stamp_ms} ms "
                    f"from vehicle(s) {names} within {self.cfg.lockstep_timeout_s:g} s; not waiting "
                    "for them until they answer again"
                )
                for v in waiting:
                    v.engaged = False
                return
            self._poll(0.002)

    def _poll(self, timeout: float) -> None:
        # A TCP link is its listener plus one socket per client: wait on all of them.
        by_fd: dict[int, UdpLink | TcpServerLink] = {}
        for v in self.links:
            for link in v.links:
                fds = link.filenos() if isinstance(link, TcpServerLink) else [link.fileno()]
                for fd in fds:
                    by_fd[fd] = link
        readable, _, _ = select.select(list(by_fd), [], [], max(0.0, timeout))
        for link in {id(by_fd[fd]): by_fd[fd] for fd in readable}.values():
            self._receive_from(self._by_link[id(link)], link)

    def _receive(self, v: VehicleLink) -> None:
        for link in v.links:
            self._receive_from(v, link)

    def _receive_from(self, v: VehicleLink, link: UdpLink | TcpServerLink) -> None:
        for data in link.recv():
            if self.cfg.lockstep:
                self._note_answers(v, data)
            v.down.push(self.t, data)

    def _note_answers(self, v: VehicleLink, data: bytes) -> None:
        # Peek at setpoints as they reach the socket (before the down-link faults), so that
        # lockstep waits for the answer, not for its injected delay. Only an echo of the
        # newest released stamp is an answer; garbage or a client's own clock is not.
        for m in v.peek(data):
            kind = m.get_type()
            if getattr(m, "target_system", v.sysid) not in (0, v.sysid):
                continue
            if kind == "SET_ATTITUDE_TARGET" and setpoint_from_attitude_target(m, self.t) is None:
                continue  # nonsense (a NaN quaternion) is refused, so it answers nothing either
            if kind in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
                stamp = int(m.time_boot_ms)
            elif kind == "SET_ACTUATOR_CONTROL_TARGET":
                stamp = int(m.time_usec) // 1000
            else:
                continue
            if stamp == v.released_stamp_ms:
                v.answered_ms = stamp
                v.engaged = True
            elif not v.engaged and 0 < v.released_stamp_ms - stamp <= ENGAGE_WINDOW_MS:
                # A client answering telemetry a little old: a free-running fleet outpaces
                # its first answers. Engage now; the next boundary waits for the newest.
                v.engaged = True
