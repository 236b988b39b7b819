"""``quadlink fly``: connect, check, arm, fly the formation, land, report (DESIGN.md s3).

The phases: CONNECTING (pre-flight), STREAMING (idle setpoints, arming, the take-off, the
switch to offboard), IDENTIFYING (``attitude.identify``), MISSION, ENDING (landing). Every
wait pumps the links (``io``) and then runs one pass of the loop (``_serve``): new telemetry
is answered as the tick planner says (``tick``), setpoints computed and sent (``setpoints``),
the failsafes watched (``watch``, on ``failsafe``'s decisions) and the status drawn.

Every control tick is clocked by a vehicle's own telemetry: a new LOCAL_POSITION_NED is a
tick for that vehicle, its stamp (on the fleet's clock, ``clock``) is the tick's time, and the
tick ends in one SET_ATTITUDE_TARGET that echoes the stamp. A follower's tick uses the leader's
newest state predicted to the same moment; with ``flight.prediction`` both are predicted over
the vehicle's measured loop delay to when the setpoint will act.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.logs.tlog_writer import TlogWriter
from quadlink.mavlink.link import Link

from ..errors import FlightError
from ..mavlink import codec, mav
from ..mavlink.session import PX4, Session
from . import checks, preflight
from .clock import FleetClock, scenario_offset_s
from .control import Kinematics
from .gains import GainNotes, GainPlanner, compile_kernels, fleet_lag_s, loop_delay_s, outer_loop
from .identifying import InFlightIdentification
from .io import FlightIO, Log
from .live import LiveFeed, Sink
from .plan import MissionPlan, plan_lines, plan_mission, ref_shift
from .record import FlightResult, Track, flight_result, world_values
from .setpoints import Setpoints
from .states import FLYING, LOST
from .status import Row, Snapshot, StatusView
from .tick import (
    CONNECTING,
    ENDING,
    IDENTIFYING,
    MISSION,
    STREAMING,
    leader_wait_s,
)
from .vehicle import FlightVehicle, flight_order, mission_now
from .watch import Watch

STREAM_BEFORE_OFFBOARD_S = 1.2  # PX4: setpoints must stream > 1 s before OFFBOARD is taken
IDENTIFY_BUDGET_S = 60.0  # wall time the in-flight identification may add to the offboard wait
OFFBOARD_TRIES = 3  # a switch refused because the stream broke is asked again after a fresh one
WALL_LOSS_S = 1.0  # no telemetry this long on the loop's own clock: lost, whatever the vehicles' clocks say


class Mission:
    def __init__(
        self,
        s: Scenario,
        urls: dict[str, str],
        tlog: TlogWriter,
        log: Log,
        *,
        embedded: bool = False,
        known_hover: float | None = None,
        keys: Mapping[str, bytes | None] | None = None,
        view: Sink | None = None,
    ) -> None:
        """embedded: the vehicles are a sitl_mock fleet started for this flight (origins at
        their spawn points, disturbance events on its scenario clock); known_hover: its true
        hover throttle, used where the config gives none; keys: each vehicle's MAVLink 2
        signing key (``config.signing_keys``), None or absent: its link is unsigned; view: where
        the live view's messages go (``view.publisher.LiveView``), None: no view."""
        self.s = s
        self.embedded = embedded
        self.known_hover = known_hover
        vehicles = []
        for i, vc in enumerate(flight_order(s.vehicles)):
            key = (keys or {}).get(vc.name)
            timeout = s.flight.connect_timeout_s
            link = Link(urls[vc.name], tlog, connect_timeout_s=timeout, signing_key=key, link_id=i)
            vehicles.append(FlightVehicle(i, vc, Session(vc.name, link, vc.autopilot, vc.sysid)))
        self.io = FlightIO(vehicles, tlog, log, serve=self._serve)
        self.vehicles = vehicles
        self.log = log
        self.leader = vehicles[0]
        self.phase = CONNECTING
        self.tracks = [Track() for _ in vehicles]
        self.status = StatusView(s.flight.status_hz)
        self._hz = s.flight.telemetry_hz or s.rates.outer_hz
        self._period_ms = 1000.0 / s.rates.outer_hz
        self.clock = FleetClock(self._period_ms)
        self._offboard: list[tuple[FlightVehicle, Any]] = []
        self._taking_off = False
        self._lockstep = embedded and s.flight.sim is not None and s.flight.sim.lockstep
        # A lockstep simulator may hold everyone's telemetry while it waits for an answer
        self._wall_loss_s = WALL_LOSS_S + (
            s.flight.sim.lockstep_timeout_s if self._lockstep and s.flight.sim is not None else 0.0
        )
        self.watch = Watch(s, vehicles, self.io, self.clock, self.status, self.tracks, self._wall_loss_s)
        self.gain_planner = GainPlanner(s)
        self._gain_notes = GainNotes(log)
        self.identification = InFlightIdentification(
            s, vehicles, self.io, self.watch, self.gain_planner, self._gain_notes, self._lockstep
        )
        plan = plan_mission(s, ref_shift(s), 0.0)  # replaced at mission start
        wait = leader_wait_s(self._lockstep)
        self.setpoints = Setpoints(
            s, vehicles, self.io, self.watch, self.tracks, plan, self.clock, self.identification, wait
        )
        self._offset_at_start: dict[str, float] = {}  # each clock's offset [ms] as the mission began
        self.live = LiveFeed(s, vehicles, self.tracks, view) if view is not None else None

    @property
    def stop_requested(self) -> bool:
        """Set (a signal): land every vehicle, then stop; every wait raises KeyboardInterrupt."""
        return self.io.stop_requested

    @stop_requested.setter
    def stop_requested(self, value: bool) -> None:
        self.io.stop_requested = value

    @property
    def plan(self) -> MissionPlan:
        return self.setpoints.plan

    # ------------------------------------------------------------------ the whole flight
    def run(self, duration_s: float | None = None) -> FlightResult:
        s = self.s
        duration = duration_s if duration_s is not None else s.duration_s
        interrupted = False
        completed = False
        try:
            self._prepare()
            self._engage()
            completed = self._mission(duration)
        except KeyboardInterrupt:
            interrupted = True
            self.log("quadlink fly: interrupted: landing every vehicle")
        finally:
            self.stop_requested = False
            try:
                self.phase = ENDING
                self.watch.land_all()
            except KeyboardInterrupt:
                interrupted = True
                still = self.watch.still_flying()
                flying = ", ".join(self.watch.last_seen(still)) or "none"
                self.log(f"quadlink fly: warning: interrupted again: still flying: {flying}")
                self.watch.event(
                    None, f"interrupted while landing; still flying: {', '.join(v.name for v in still)}"
                )
            self.status.close()
            self._publish(final=True)
            for v in self.vehicles:
                v.session.link.close()
        return self._result(completed, interrupted)

    def _prepare(self) -> None:
        s, f = self.s, self.s.flight
        compile_kernels(s, self.log)
        self.log(f"quadlink fly: {s.name}: {len(self.vehicles)} vehicles, waiting for their heartbeats")
        preflight.wait_heartbeats(self.io, f.connect_timeout_s)
        preflight.setup_streams(self.io, self._hz, f.preflight_timeout_s, need_home=f.world_frame == "gps")
        found = preflight.read_parameters(self.io, s, f.preflight_timeout_s, self.known_hover)
        preflight.place_in_world(self.io, s, f.preflight_timeout_s, spawn_origins=self.embedded)
        if self._lockstep:  # a lockstep fleet's first replies are of its free run: seconds, not a link
            for v in self.vehicles:
                _keep_newest_lags(v)
        delay = loop_delay_s(s, fleet_lag_s(self.vehicles), self._lockstep)
        for v in self.vehicles:
            assert v.profile is not None
            gains, note = self.gain_planner.gains(v.cfg, v.session.autopilot, v.profile.weight_n, delay)
            self._gain_notes.say(v.name, note)
            v.loop = outer_loop(s, v.role, gains, v.profile)
            v.loop.warm_up()
        plan = self._preflight_plan()
        start = checks.start_positions(self.s, plan, [v.name for v in self.vehicles])
        found += checks.checks(self.vehicles, s, start, plan.reference, plan.frame_yaw_rad)
        failed = [c for c in found if not c.ok]
        for c in found:
            self.log(f"  {'PASS' if c.ok else 'FAIL'}  {c.name}: {c.detail}")
        if failed:
            raise FlightError(
                f"pre-flight: {len(failed)} check(s) failed, first: {failed[0].name}: {failed[0].detail}"
            )
        for v in self.vehicles:
            self.io.log_text(f"ql vehicle {v.index} {v.name} {v.role} sysid {v.session.sysid}")

    def _preflight_plan(self) -> MissionPlan:
        """The mission as it would start now, its slots in the frame the flight will use, so
        that the checks see what is flown."""
        a = self.leader.session.telemetry.attitude
        yaw = float(a.euler_enu_flu[2]) if a is not None else 0.0
        return plan_mission(self.s, ref_shift(self.s), yaw)

    def _mission_plan(self) -> MissionPlan:
        """At mission start, from where every vehicle is: heading and joins."""
        lk = self.leader.kin
        assert lk is not None
        followers: list[Kinematics | None] = [None] * (len(self.vehicles) - 1)
        for v in self.vehicles[1:]:
            followers[v.slot] = v.kin
        return plan_mission(self.s, ref_shift(self.s), lk.yaw, lk, followers)

    # ------------------------------------------------------------------ arming
    def _engage(self) -> None:
        f = self.s.flight
        self.phase = STREAMING
        for v in self.vehicles:
            v.stream_first_ms = v.stream_last_ms = -1
        self._wait_for_stream()
        # Ours to land from the moment the arm is sent: a refusal or a time-out elsewhere in
        # the fleet (or Ctrl-C meanwhile) must not leave the ones that did arm uncommanded
        for v in self.vehicles:
            v.armed_by_us = True
        self._command_all("arming", lambda v: v.session.arm(True))
        if f.start == "takeoff":
            self._takeoff()
        # PX4 takes OFFBOARD only from a stream it has seen unbroken for a second: arming or a
        # take-off can break ours (a stall on a loaded machine is seconds of a free-running
        # fleet's time), so the stream is checked again right before the switch, and a switch
        # refused meanwhile is asked again once the stream has run for long enough.
        todo = list(self.vehicles)
        for attempt in range(1, OFFBOARD_TRIES + 1):
            self._wait_for_stream()
            self._offboard += [(v, v.session.set_offboard()) for v in todo]
            # The mission starts in _serve(), in the same pass that reads the last accepted
            # COMMAND_ACK: the telemetry that came with it is the mission's first tick.
            self.io.wait_for(
                "switching to offboard: no answer",
                lambda: (
                    self.phase == MISSION
                    or (self.phase == STREAMING and all(p.done for _, p in self._offboard))
                ),
                f.preflight_timeout_s + (IDENTIFY_BUDGET_S if self.s.attitude.identify else 0.0),
            )
            if self.phase == MISSION:
                break
            refused = [(v, p) for v, p in self._offboard if not p.ok]
            v, p = refused[0]
            if attempt == OFFBOARD_TRIES or p.result != mav.MAV_RESULT_DENIED:
                raise FlightError(f"{checks.where(v)}: switching to offboard refused: {p.error}")
            self.log(f"quadlink fly: {v.name}: offboard refused ({p.error}): streaming again, then retrying")
            todo = [v for v, _ in refused]
            self._offboard = [(v, p) for v, p in self._offboard if p.ok]
        self.log("quadlink fly: every vehicle armed and in offboard: mission started")

    def _wait_for_stream(self) -> None:
        self.io.wait_for(
            "setpoint stream: telemetry stopped",
            lambda: all(
                v.stream_last_ms - v.stream_first_ms >= STREAM_BEFORE_OFFBOARD_S * 1000 for v in self.vehicles
            ),
            self.s.flight.preflight_timeout_s,
        )

    def _start_mission(self) -> None:
        if not all(p.ok for _, p in self._offboard):
            return  # _engage decides: ask again, or give up
        lp = self.leader.session.telemetry.position
        assert lp is not None
        newest = lp.stamp_ms - self.leader.clock_offset_ms  # in ms: exact (clock.mission_time_s)
        self.clock.t0_ms = newest if self.leader.session.new_position else newest + self._period_ms
        self.setpoints.start(self._mission_plan())
        self.setpoints.next_timesync.clear()  # TIMESYNC on the mission's clock: its first tick asks
        for v in self.vehicles:
            assert v.loop is not None
            v.loop.reset(airborne=self.s.flight.start == "takeoff")
            v.state = FLYING
            v.offboard_seen = False
            v.schedule.clear()
            v.bias.reset()
            if v.kin is not None and v.kin_stamp_ms >= 0:  # re-stamped on the mission clock
                v.kin.t = self.clock.mission_time(v.kin_stamp_ms, v.clock_offset_ms)
            _keep_newest_lags(v)
            self._log_world(v)
            self._offset_at_start[v.name] = v.clock_offset_ms
        self._log_plan()
        if self.live is not None:
            self.live.on_plan(self.plan)
        self.phase = MISSION

    def _log_world(self, v: FlightVehicle) -> None:
        """Where v is in the world and on the mission clock (``record.world_values``)."""
        assert self.clock.t0_ms is not None
        t0 = self.clock.t0_ms
        self.io.log_message(codec.world_record(v.index, t0, world_values(v, self.plan, t0)))

    def _log_plan(self) -> None:
        for line in plan_lines(self.plan, [v.name for v in self.vehicles]):
            self.log(line)

    def _command_all(self, what: str, send: Any) -> None:
        pend = [(v, send(v)) for v in self.vehicles]
        self.io.wait_for(
            f"{what}: no answer", lambda: all(p.done for _, p in pend), self.s.flight.preflight_timeout_s
        )
        bad = [(v, p) for v, p in pend if not p.ok]
        if bad:
            v, p = bad[0]
            raise FlightError(f"{checks.where(v)}: {what} refused: {p.error}")

    def _takeoff(self) -> None:
        alt = self.s.flight.takeoff_altitude_m
        if self.vehicles[0].session.autopilot != PX4:  # ArduPilot takes off in GUIDED
            self._command_all("switching to GUIDED", lambda v: v.session.set_offboard())
        self._taking_off = True
        self._command_all("take-off", lambda v: v.session.takeoff(alt))

        def up() -> bool:
            return all((p := v.world_position()) is not None and p[2] >= alt - 0.3 for v in self.vehicles)

        self.io.wait_for(f"take-off to {alt:g} m: not reached", up, self.s.flight.preflight_timeout_s + 60.0)
        self._taking_off = False

    # ------------------------------------------------------------------ the mission
    def _mission(self, duration: float) -> bool:
        while not self.stop_requested:
            self.io.pump(0.002)
            self._serve()
            if self.watch.mission_end_reason:
                self.log(f"quadlink fly: mission ended early: {self.watch.mission_end_reason}")
                return False
            if self._flown_for(duration):
                return True
            if all(v.state == LOST for v in self.vehicles):
                self.watch.event(None, "every vehicle lost: ending the mission")
                return False
        raise KeyboardInterrupt

    def _flown_for(self, duration: float) -> bool:
        """The mission is over once every vehicle not lost has reported its time past
        ``duration``: ending at the first one's would keep or drop the others' ticks of that
        moment by which of their reports happened to be read in the same pass."""
        alive = [v.kin.t for v in self.vehicles if v.state != LOST and v.kin is not None]
        return self.clock.t0_ms is not None and bool(alive) and min(alive) >= duration

    def _mission_now(self) -> float | None:
        return mission_now(self.clock, self.vehicles)

    def _serve(self) -> None:
        """One pass of the loop, after the links were pumped: the phase's next step, every
        vehicle's new telemetry, the followers' batch, the record, the watch, the status."""
        wall = time.monotonic()
        if (
            self.phase == STREAMING
            and len(self._offboard) == len(self.vehicles)
            and all(p.done for _, p in self._offboard)
        ):
            if self.s.attitude.identify and all(p.ok for _, p in self._offboard):
                self.phase = IDENTIFYING
                self.identification.begin()
            else:
                self._start_mission()
        if self.phase == IDENTIFYING and self.identification.finished():
            self._start_mission()
        for v in self.vehicles:
            if not v.session.new_position or v.session.telemetry.attitude is None:
                continue
            if self.setpoints.waits_for_leader(v, wall, self.phase):
                continue
            v.session.new_position = False
            v.pending_since = None
            self.setpoints.on_telemetry(v, self.phase, self._taking_off)
        self.setpoints.step_followers()
        self.setpoints.record_pass()
        if self.phase == MISSION:
            self.watch.check()
        self.status.maybe_draw(self.phase, self._snapshot)
        self._publish(final=False)

    def _publish(self, final: bool) -> None:
        """The live view's turn. It may never stop the flight or its landing: a view that fails
        is turned off, with one warning."""
        if self.live is None:
            return
        try:
            if final:
                self.live.flush(self.phase, self._mission_now(), self.watch.events)
            else:
                self.live.maybe_publish(self.phase, self._mission_now(), self.watch.events)
        except Exception as exc:
            self.live = None
            self.log(f"quadlink fly: warning: live view stopped: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ the end
    def _snapshot(self) -> Snapshot:
        """What the status view shows, at one refresh."""
        rows = []
        for v in self.vehicles:
            s, e = v.session, self.tracks[v.index].last_err
            kin_t = v.kin.t if v.kin is not None else None
            err = float(np.linalg.norm(e)) if e is not None else None
            rows.append(Row(v.name, s.mode_name, s.armed, v.state, kin_t, err, v.last_thrust_norm, v.clamps))
        return Snapshot(self._mission_now(), self.s.duration_s, rows)

    def _result(self, completed: bool, interrupted: bool) -> FlightResult:
        t0 = self.leader.session.scenario_t0_ms
        scenario_t0 = self.leader.fleet_time_s(t0) if self.embedded and t0 is not None else None
        return flight_result(
            self.s,
            self.vehicles,
            self.watch.events,
            self.tracks,
            self.plan,
            ref_shift(self.s),
            self.setpoints.tick_latency_s,
            self._offset_at_start,
            scenario_offset_s(scenario_t0, self.clock.t0_ms),
            (completed, interrupted, str(self.io.tlog.path)),
        )


def _keep_newest_lags(v: FlightVehicle, keep: int = 4) -> None:
    """Lags measured while the fleet ran free (before our stream paced it) are not the loop's:
    keep only the newest, measured while streaming."""
    if len(v.session.lag_samples) > keep:
        recent = list(v.session.lag_samples)[-keep:]
        v.session.lag_samples.clear()
        v.session.lag_samples.extend(recent)
