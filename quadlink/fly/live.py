"""What ``quadlink fly`` tells the live view (``quadlink.view``): the hello at start, the
reference path once the mission is planned, a frame of the fleet every ``period_s`` of wall
time, and every event, warning and STATUSTEXT as it comes.

A frame is built after the pass's setpoints have all gone out (``Mission._serve`` calls
``maybe_publish`` last), and handed to a sink that never blocks (``view.publisher``)."""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Protocol

import numpy as np

from quadlink.config.scenario import Scenario

from ..view import messages
from .plan import MissionPlan, ref_shift
from .record import Track
from .states import FLYING, HOLDING, LANDED, LANDING, LOST, RELEASED, WAITING
from .vehicle import Event, FlightVehicle, flight_order

PERIOD_S = 0.05  # 20 frames a second of wall time
PATH_POINTS = 400  # the reference path drawn on the map
RATE_WINDOW_S = 1.0  # setpoint rate: ticks over this much mission time
STALE_S = 0.5  # link age the table calls stale
ALERTS = {
    LOST: "link lost",
    HOLDING: "holding (failsafe)",
    LANDING: "landing",
    LANDED: "landed",
    RELEASED: "released: left offboard",
}


class Sink(Protocol):
    def send(self, msg: dict[str, Any] | bytes) -> None: ...


def hello(s: Scenario) -> dict[str, Any]:
    """What the view is told first (before the fleet starts, so that every log line shows):
    the vehicles in the flight's order, the leader first (``Mission``), and the limits."""
    lim = s.limits
    fence = None
    if lim.geofence_min_enu_m is not None and lim.geofence_max_enu_m is not None:
        fence = [messages.vec(lim.geofence_min_enu_m), messages.vec(lim.geofence_max_enu_m)]
    return {
        "type": "hello",
        "mode": "live",
        "name": s.name,
        "duration": s.duration_s,
        "vehicles": [
            {
                "name": v.name,
                "role": v.role,
                "tol": lim.leader_tolerance_m if v.role == "leader" else lim.formation_tolerance_m,
            }
            for v in flight_order(s.vehicles)
        ],
        "fence": fence,
        "sep": lim.min_separation_m,
        "battery_min": s.flight.battery_min_pct,
    }


class LiveFeed:
    def __init__(self, s: Scenario, vehicles: list[FlightVehicle], tracks: list[Track], sink: Sink) -> None:
        self.s = s
        self.vehicles = vehicles
        self.tracks = tracks
        self.sink = sink
        self._next = 0.0
        self._events_sent = 0
        self._texts_seen = [0] * len(vehicles)
        self._ticks: list[deque[tuple[float, int]]] = [deque() for _ in vehicles]
        self.frames = 0
        self._last_t: float | None = None
        self.build_s: list[float] = []  # the loop's time per frame: built, encoded, handed over

    def on_plan(self, plan: MissionPlan) -> None:
        """The mission's reference, known at its start: the path the map draws."""
        t = np.linspace(0.0, self.s.duration_s, PATH_POINTS)
        pos = plan.reference(t).pos + ref_shift(self.s)
        path = [messages.path_point(ti, p) for ti, p in zip(t, pos, strict=True)]
        self.sink.send({"type": "plan", "ref": path})

    def maybe_publish(self, phase: str, now_t: float | None, events: list[Event]) -> None:
        """Every new event now, and a frame if one is due. now_t: the mission's time (None
        before it; once it ran, a fleet all lost keeps the last time it had, so that the page
        shows them lost)."""
        self._events(events)
        wall = time.monotonic()
        if wall < self._next:
            return
        self.publish(phase, now_t, wall)

    def publish(self, phase: str, now_t: float | None, wall: float | None = None) -> None:
        """A frame now (``maybe_publish``; the flight's last one, after the landing)."""
        wall = time.monotonic() if wall is None else wall
        self._next = wall + PERIOD_S
        if now_t is None:
            now_t = self._last_t
        self._last_t = now_t
        self._texts()
        n = len(self.vehicles)
        num = np.full((n, len(messages.NUM_COLUMNS)), np.nan)
        armed: list[bool | None] = []
        alerts: list[str | None] = []
        for i, v in enumerate(self.vehicles):
            hb = v.session.heartbeat
            self._numbers(v, wall, num[i])
            armed.append(hb.armed if hb is not None else None)
            alerts.append(self._alert(v, wall))
        modes = [v.session.mode_name for v in self.vehicles]
        states = [v.state for v in self.vehicles]
        # The reference point is where the leader's newest tick aimed (the flight computed it)
        ref = num[0, 4:7] if n and np.all(np.isfinite(num[0, 4:7])) else None
        self.sink.send(messages.frame_text(now_t, phase, ref, num, modes, armed, states, alerts))
        self.frames += 1
        if len(self.build_s) < 100_000:
            self.build_s.append(time.monotonic() - wall)

    def figures(self) -> dict[str, Any]:
        """What the view cost the loop (metrics.json ``view``): frames built, and the loop's
        time per frame [ms] (median, p99, max)."""
        b = np.array(self.build_s) * 1e3
        pct = (lambda q: float(np.percentile(b, q))) if b.size else (lambda q: None)
        return {
            "frames": self.frames,
            "build_ms": {"median": pct(50), "p99": pct(99), "max": float(b.max()) if b.size else None},
        }

    def flush(self, phase: str, now_t: float | None, events: list[Event]) -> None:
        """At the flight's end: the events the last pass did not see, and the fleet as it ended."""
        self._events(events)
        self.publish(phase, now_t)

    def _events(self, events: list[Event]) -> None:
        for e in events[self._events_sent :]:
            kind = "failsafe" if e.fails else "event"
            self.sink.send(messages.event(e.t_mission_s, e.vehicle or None, kind, e.what))
        self._events_sent = len(events)

    def _texts(self) -> None:
        for i, v in enumerate(self.vehicles):
            seen, n = self._texts_seen[i], v.session.statustext_count
            if n == seen:
                continue
            texts = list(v.session.statustext)[-min(n - seen, len(v.session.statustext)) :]
            for text in texts:
                self.sink.send(messages.event(None, v.name, "text", text))
            self._texts_seen[i] = n

    def _numbers(self, v: FlightVehicle, wall: float, row: np.ndarray) -> None:
        """v's row of the frame (``messages.NUM_COLUMNS``); what is unknown stays NaN."""
        t = v.session.telemetry
        k, err = v.kin, self.tracks[v.index].last_err
        pos = v.world_position()
        if pos is not None:
            row[0:3] = pos
        if t.attitude is not None:
            row[3] = t.attitude.euler_enu_flu[2]
            row[8] = v.tilt_rad()
        if k is not None and err is not None:
            row[4:7] = k.pos + err
            row[7] = math.sqrt(float(err @ err))
        if t.position_wall > 0:
            row[9] = wall - t.position_wall
        row[10] = t.position_rate_hz()
        sp = self._sp_rate(v)
        if sp is not None:
            row[11] = sp
        if t.battery_remaining is not None and t.battery_remaining >= 0:
            row[12] = t.battery_remaining

    def _sp_rate(self, v: FlightVehicle) -> float | None:
        """Setpoints a second of mission time, over the last RATE_WINDOW_S."""
        if v.kin is None or v.state == WAITING:
            return None
        q = self._ticks[v.index]
        if not q or v.kin.t > q[-1][0]:
            q.append((v.kin.t, v.ticks))
        while len(q) > 2 and q[-1][0] - q[1][0] >= RATE_WINDOW_S:
            q.popleft()
        if len(q) < 2 or q[-1][0] <= q[0][0]:
            return None
        return (q[-1][1] - q[0][1]) / (q[-1][0] - q[0][0])

    def _alert(self, v: FlightVehicle, wall: float) -> str | None:
        if v.state in ALERTS:
            return ALERTS[v.state]
        if v.land_at_s is not None:
            return f"holding: lands at t = {v.land_at_s:.1f} s"
        t = v.session.telemetry
        if v.state == FLYING and t.position_wall > 0 and wall - t.position_wall > STALE_S:
            return f"no telemetry for {wall - t.position_wall:.1f} s"
        pct = t.battery_remaining
        if pct is not None and 0 <= pct < self.s.flight.battery_min_pct:
            return f"battery {pct} %"
        if math.isnan(v.tilt_rad()) and v.state == FLYING:
            return "no attitude"
        return None
