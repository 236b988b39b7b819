"""The failsafes on the flight's side: once per control period a snapshot of each vehicle
(``failsafe.VehicleView``) is handed to the pure decisions of ``failsafe``, and the actions
they return are carried out here, in their order: events, holds, landings, resumes. At the end
every vehicle quadlink armed is told to land until it is seen disarmed."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence

import numpy as np

from quadlink.config.scenario import Scenario

from ..errors import FlightError
from ..mavlink import mav
from ..mavlink.session import PX4
from . import failsafe
from .clock import FleetClock, rebased_offset_ms
from .failsafe import (
    ASK_HEARTBEAT,
    HOLD,
    HOLD_THEN_LAND,
    LAND,
    REBASE_CLOCK,
    RESUME,
    Action,
    Bounds,
    Do,
    FleetView,
    Landing,
    Mark,
    Note,
    Rules,
    VehicleView,
    WatchSchedule,
    landing_done,
    landing_targets,
)
from .io import FlightIO
from .record import Track
from .states import FLYING, HOLDING, LANDED, LANDING, LOST
from .status import StatusView
from .vehicle import Event, FlightVehicle, mission_now
from .verdict import watch_for

LAND_RETRY_S = 1.0  # the land command again, until the vehicle is seen disarmed
LOST_LAND_WAIT_S = 5.0  # how long the end waits for vehicles that stay lost


def rules_of(s: Scenario, wall_loss_s: float) -> Rules:
    lim, f = s.limits, s.flight
    top = lim.geofence_max_enu_m[2] if lim.geofence_max_enu_m is not None else 120.0
    lo, hi = lim.geofence_min_enu_m, lim.geofence_max_enu_m
    return Rules(
        f.telemetry_timeout_s,
        wall_loss_s,
        f.hold_s,
        f.leader_lost,
        Bounds(lim.max_error_m, lim.max_speed_m_s, lim.max_altitude_m or top),
        lim.min_separation_m,
        (lo, hi) if lo is not None and hi is not None else None,
    )


class Watch:
    def __init__(
        self,
        s: Scenario,
        vehicles: list[FlightVehicle],
        io: FlightIO,
        clock: FleetClock,
        status: StatusView,
        tracks: list[Track],
        wall_loss_s: float,
    ) -> None:
        self.s = s
        self.vehicles = vehicles
        self.leader = vehicles[0]
        self.io = io
        self.clock = clock
        self.status = status
        self.tracks = tracks
        self.rules = rules_of(s, wall_loss_s)
        self.schedule = WatchSchedule(1.0 / s.rates.outer_hz, s.flight.telemetry_timeout_s)
        self.events: list[Event] = []
        self.mission_end_reason = ""
        self.leader_lost_at: float | None = None
        self._lost_at_end: dict[str, float] = {}

    # ------------------------------------------------------------------ the pass
    def check(self) -> None:
        """One pass of the watch, if it is due: per vehicle trust, link, mode, divergence and
        a held vehicle's landing; then the leader, the separation, the tolerances."""
        now = mission_now(self.clock, self.vehicles)
        if not self.schedule.due(now, self.io.alive_s, self._silent_s()):
            return
        assert now is not None
        r = self.rules
        fleet = self._fleet(now)
        for v in self.vehicles:
            view = self._view(v, alerts=True)
            for decide in (
                failsafe.trust,
                lambda x: failsafe.link(x, fleet, r),
                failsafe.mode,
                lambda x: failsafe.diverging(x, r),
                lambda x: failsafe.land_due(x, now),
            ):
                if self.apply(decide(view)):
                    view = self._view(v)  # what was done is in the next snapshot
        views = self._views()
        if self.apply(failsafe.leader(views[0], views[1:], self._fleet(now), r)):
            views = self._views()
        if self.apply(failsafe.separation(views, now, r)):
            views = self._views()
        for v, view in zip(self.vehicles, views, strict=True):
            if v.watch is None:
                v.watch = watch_for(self.s, v.role)
            self.apply(failsafe.tolerance(view, v.watch, now))

    def _silent_s(self) -> float:
        return self.io.alive_s - max(x.rx_alive_s for x in self.vehicles)

    def _fleet(self, now: float) -> FleetView:
        return FleetView(
            now, self._silent_s(), time.monotonic(), self.leader_lost_at, bool(self.mission_end_reason)
        )

    def _views(self) -> list[VehicleView]:
        return [self._view(v) for v in self.vehicles]

    def _view(self, v: FlightVehicle, alerts: bool = False) -> VehicleView:
        """v as the decisions see it; alerts: with what its session has noticed since the last
        look (taken from it)."""
        s, k = v.session, v.kin
        p, hb = s.telemetry.position, s.heartbeat
        err = self.tracks[v.index].last_err
        taken: tuple[str, ...] = ()
        if alerts:
            taken = tuple(s.alerts)
            s.alerts.clear()
        return VehicleView(
            v.index,
            v.name,
            v.state,
            is_leader=v is self.leader,
            taken_over=v.taken_over,
            kin_t=k.t if k is not None else None,
            pos=k.pos if k is not None else None,
            vel=k.vel if k is not None else None,
            newest_t=self.clock.mission_time(p.stamp_ms, v.clock_offset_ms) if p is not None else None,
            error_m=float(np.linalg.norm(err)) if err is not None else None,
            lost_at_s=v.lost_at_s,
            back_wall=v.back_wall,
            heartbeat_wall=hb.wall if hb is not None else None,
            in_offboard=s.in_offboard,
            left_offboard=s.left_offboard,
            offboard_seen=v.offboard_seen,
            mode_name=s.mode_name,
            alerts=taken,
            rebooted=s.rebooted,
            reboot_handled=v.reboot_handled,
            position_reboots=s.position_reboots,
            positions_since_reboot=s.positions_since_reboot,
            rebased=v.rebased,
            land_at_s=v.land_at_s,
        )

    # ------------------------------------------------------------------ the actions
    def apply(self, actions: Sequence[Action]) -> bool:
        """Carry the actions out, in their order; False: there were none."""
        for a in actions:
            if isinstance(a, Note):
                self.event(None if a.vehicle is None else self.vehicles[a.vehicle], a.what, a.fails)
            elif isinstance(a, Mark):
                assert a.vehicle is not None or a.field in ("leader_lost_at", "mission_end_reason")
                setattr(self if a.vehicle is None else self.vehicles[a.vehicle], a.field, a.value)
            else:
                self._do(a)
        return bool(actions)

    def _do(self, a: Do) -> None:
        v = self.vehicles[a.vehicle]
        if a.what == HOLD:
            self.hold(v)
        elif a.what == LAND:
            self.land(v)
        elif a.what == HOLD_THEN_LAND:
            self.hold_then_land(v)
        elif a.what == RESUME:
            self._resume(v)
        elif a.what == ASK_HEARTBEAT:
            v.session.request_message(mav.MAVLINK_MSG_ID_HEARTBEAT)
        elif a.what == REBASE_CLOCK:
            self._rebase_clock(v)
        else:
            raise AssertionError(f"unknown action {a}")

    def _rebase_clock(self, v: FlightVehicle) -> None:
        """A rebooted vehicle's clock starts again near 0 (``clock.rebased_offset_ms``)."""
        p = v.session.telemetry.position
        others = [
            x.fleet_time_s(x.session.telemetry.position.stamp_ms)
            for x in self.vehicles
            if x is not v and x.state != LOST and x.session.telemetry.position is not None
        ]
        if p is None or not others:
            return
        v.offset_samples.clear()
        offset = rebased_offset_ms(p.stamp_ms, others)
        assert offset is not None
        v.clock_offset_ms = offset

    def _resume(self, v: FlightVehicle) -> None:
        assert v.loop is not None
        v.loop.reset(airborne=True)  # (re)entering offboard: integrators start again
        v.schedule.clear()
        v.bias.reset()
        v.state = FLYING

    def fenced(self, v: FlightVehicle) -> bool:
        """Outside the geofence: held (``failsafe.geofence``); no setpoint is sent."""
        return self.apply(failsafe.geofence(v.index, v.kin.pos if v.kin is not None else None, self.rules))

    def hold_then_land(self, v: FlightVehicle) -> None:
        at = failsafe.hold_then_land_at(v.state, mission_now(self.clock, self.vehicles), self.s.flight.hold_s)
        if at is not None:
            self.hold(v)
            v.land_at_s = at

    def hold(self, v: FlightVehicle) -> None:
        v.state = HOLDING
        if v.session.autopilot == PX4:
            v.session.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
        else:
            v.session.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)

    def land(self, v: FlightVehicle) -> None:
        if v.taken_over:  # the last guard: a vehicle a pilot took is never commanded
            return
        v.state = LANDING
        v.session.land()

    def event(self, v: FlightVehicle | None, what: str, fails: bool = True) -> None:
        now = mission_now(self.clock, self.vehicles)
        t = now if now is not None else math.nan
        name = v.name if v is not None else "fleet"
        self.events.append(Event(t, name, what, fails, self.io.alive_s))
        self.status.note(f"t = {t:6.2f} s  {name}: {what}")
        self.io.log_text(f"ql {name}: {what}"[:50], mav.MAV_SEVERITY_WARNING)

    # ------------------------------------------------------------------ the end
    def land_all(self) -> None:
        """Every vehicle quadlink armed and no pilot took over is told to land, lost or not,
        and told again every LAND_RETRY_S until its heartbeats say disarmed (a link that
        comes back hears it at once), for disarm_timeout_s at most; vehicles lost all along are
        waited for LOST_LAND_WAIT_S only. The exit names whoever was last seen flying."""
        # Lost when the end began, and not heard since: telling one to land makes it LANDING,
        # which must not turn the short wait for the lost into the whole disarm timeout.
        self._lost_at_end = {v.name: v.rx_alive_s for v in self.vehicles if v.state == LOST}
        if not self._landing_view():
            return
        targets = landing_targets(self._landing_view())
        if not targets:
            return
        started = time.monotonic()
        sent: dict[str, float] = {}

        def done() -> bool:
            now = time.monotonic()
            view = self._landing_view()  # once a poll: a fleet of hundreds is polled every 10 ms
            due = set(landing_targets(view))
            for v in self.vehicles:
                if v.name in due and now - sent.get(v.name, -1e9) >= LAND_RETRY_S:
                    sent[v.name] = now
                    self.land(v)
            return landing_done(view, now - started, LOST_LAND_WAIT_S)

        finished = done()  # every target told once before anything can interrupt the wait
        self.io.log(f"quadlink fly: landing {len(targets)} vehicle(s), waiting for them to disarm")
        with contextlib.suppress(FlightError):  # the wait's end is reported just below
            if not finished:
                self.io.wait_for("landing", done, self.s.flight.disarm_timeout_s, poll_s=0.01)
        for v in self.vehicles:
            if v.session.confirmed_disarmed and v.armed_by_us:
                v.state = LANDED
        still = self.still_flying()
        if still:
            self.event(None, f"still flying at exit (last seen armed): {', '.join(self.last_seen(still))}")

    def still_flying(self) -> list[FlightVehicle]:
        """The vehicles still to be told to land (``failsafe.landing_targets``)."""
        targets = set(landing_targets(self._landing_view()))
        return [v for v in self.vehicles if v.name in targets]

    def _landing_view(self) -> list[Landing]:
        # Lost is silence on the loop's own clock, not the state: telling a lost vehicle to
        # land makes it LANDING, and a fleet that died must not then be waited for as if it
        # could answer (a killed simulator held the exit for the whole disarm timeout)
        quiet = max(self.s.flight.telemetry_timeout_s, self.rules.wall_loss_s)
        return [
            Landing(
                v.name,
                v.armed_by_us,
                v.taken_over,
                v.session.confirmed_disarmed,
                self._still_lost(v) or self.io.alive_s - v.rx_alive_s > quiet,
            )
            for v in self.vehicles
        ]

    def _still_lost(self, v: FlightVehicle) -> bool:
        silent_since = self._lost_at_end.get(v.name)
        return v.state == LOST or (silent_since is not None and v.rx_alive_s == silent_since)

    def last_seen(self, vehicles: list[FlightVehicle]) -> list[str]:
        out = []
        for v in vehicles:
            pos = v.world_position()
            where = "?" if pos is None else f"{pos[2]:.1f} m up"
            ago = self.io.alive_s - v.rx_alive_s
            out.append(f"{v.name} ({where}, {ago:.1f} s ago)")
        return out
