"""``quadlink fly``: connect, check, arm, fly the formation, land, report (DESIGN.md s3).

Every control tick is clocked by a vehicle's own telemetry: a new LOCAL_POSITION_NED is a
tick for that vehicle, its stamp (on the fleet's clock) is the tick's time, and the tick ends
in one SET_ATTITUDE_TARGET that echoes the stamp. A follower's tick uses the leader's newest
state predicted to the same moment; with ``flight.prediction`` both are predicted over the
vehicle's measured loop delay to when the setpoint will act.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.logs.tlog_writer import TlogWriter
from quadlink.mavlink.link import Link
from quadlink.model.formation import offsets_in_world
from quadlink.model.mission import Join

from ..control.gains import GainSet
from ..control.leader import Limits
from ..errors import FlightError
from ..mavlink import codec, mav
from ..mavlink.session import PX4, Session
from . import preflight
from .checks import checks as flight_checks
from .checks import desired_positions, where
from .control import FollowerTick, Kinematics, OuterLoop, followers_step, joining
from .failsafe import Bounds, Landing, divergence, landing_done, landing_targets, predicted, setpoint_problem
from .gains import GainPlanner, loop_delay_s
from .identify import Identification
from .io import FlightIO, Log
from .plan import MissionPlan, plan_mission
from .record import Track, metrics_document
from .status import StatusView
from .vehicle import FLYING, HOLDING, LANDED, LANDING, LOST, RELEASED, WAITING, Event, FlightVehicle
from .verdict import failure_line, oscillating_from, watch_for

STREAM_BEFORE_OFFBOARD_S = 1.2  # PX4: setpoints must stream > 1 s before OFFBOARD is taken
IDENTIFY_BUDGET_S = 60.0  # wall time the in-flight identification may add to the offboard wait
OFFBOARD_TRIES = 3  # a switch refused because the stream broke is asked again after a fresh one
WALL_LOSS_S = 1.0  # no telemetry this long on the loop's own clock: lost, whatever the vehicles' clocks say
LAND_RETRY_S = 1.0  # the land command again, until the vehicle is seen disarmed
LOST_LAND_WAIT_S = 5.0  # how long the end waits for vehicles that stay lost
LEADER_WAIT_S = 0.003  # wall time a follower's tick may wait for the leader's same-time state
LOCKSTEP_LEADER_WAIT_S = 0.03  # ... when a lockstep simulator sends it with theirs (unless lost)
OFFSET_SAMPLES = 64
# In the mission a vehicle's clock offset follows its crystal's drift (50 ppm: 3 ms over a
# minute; more on a cheap board) from samples of its stamp against the leader's of the same
# moment: both arrived within OFFSET_TOGETHER_S of each other, and within OFFSET_NEAR_PERIODS of
# a control period of the offset held (a drift moves it by microseconds a sample, and the
# median trails a 5000 ppm drift by 3 ms; a sample a period off, the leader's report of this
# moment lost, or a stamp that jumped, is not the same moment). The median of the newest
# OFFSET_SAMPLES: no one sample moves it.
OFFSET_TOGETHER_S = 0.005
OFFSET_NEAR_PERIODS = 0.4

# phases
CONNECTING, STREAMING, IDENTIFYING, MISSION, ENDING = (
    "connecting",
    "streaming",
    "identifying",
    "mission",
    "ending",
)


@dataclass
class FlightResult:
    metrics: dict[str, Any]
    events: list[Event]
    completed: bool  # the mission ran to its end
    interrupted: bool
    ok: bool  # completed, nobody lost, released, fenced or too close, nothing diverged
    tlog_path: str
    delays_ms: dict[str, float | None] = field(default_factory=dict)


class Flight(FlightIO):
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
    ) -> None:
        """embedded: the vehicles are a sitl_mock fleet started for this flight (origins at
        their spawn points, disturbance events on its scenario clock); known_hover: its true
        hover throttle, used where the config gives none; keys: each vehicle's MAVLink 2
        signing key (``config.signing_keys``), None or absent: its link is unsigned."""
        self.s = s
        self.embedded = embedded
        self.known_hover = known_hover
        vehicles = []
        order = [v for v in s.vehicles if v.role == "leader"] + [v for v in s.vehicles if v.role != "leader"]
        for i, vc in enumerate(order):
            key = (keys or {}).get(vc.name)
            timeout = s.flight.connect_timeout_s
            link = Link(urls[vc.name], tlog, connect_timeout_s=timeout, signing_key=key, link_id=i)
            vehicles.append(FlightVehicle(i, vc, Session(vc.name, link, vc.autopilot, vc.sysid)))
        super().__init__(vehicles, tlog, log)
        self.leader = vehicles[0]
        self.phase = CONNECTING
        self.t0_ms: float | None = None  # mission start on the fleet clock
        self.events: list[Event] = []
        self.tracks = [Track() for _ in vehicles]
        self.status = StatusView(self, s.flight.status_hz)
        self.mission_end_reason = ""
        self.leader_lost_at: float | None = None
        self._next_timesync: dict[int, float] = {}
        self._hz = s.flight.telemetry_hz or s.rates.outer_hz
        self._period_ms = 1000.0 / s.rates.outer_hz
        self._offboard: list[tuple[FlightVehicle, Any]] = []
        self._taking_off = False
        self._next_watch_t = -math.inf
        self._next_watch_alive = -math.inf
        self._leader_cache: tuple[tuple[float, float], Kinematics] | None = None
        self._to_record: list[tuple[FlightVehicle, Any, float, float, int]] = []
        self._follower_batch: list[tuple[FlightVehicle, int, float, FollowerTick]] = []
        self._ref_cache: dict[float, Any] = {}
        lim = s.limits
        top = lim.geofence_max_enu_m[2] if lim.geofence_max_enu_m is not None else 120.0
        self._bounds = Bounds(lim.max_error_m, lim.max_speed_m_s, lim.max_altitude_m or top)
        # In lockstep the leader's report of the same stamp is sure to come (it is sent with
        # the followers'): wait for it longer than on a real link, so that a busy machine
        # cannot change which leader state a follower's tick uses (and a replay can rebuild it)
        lockstep = embedded and s.flight.sim is not None and s.flight.sim.lockstep
        self._leader_wait_s = LOCKSTEP_LEADER_WAIT_S if lockstep else LEADER_WAIT_S
        # A lockstep simulator may hold everyone's telemetry while it waits for an answer
        self._wall_loss_s = WALL_LOSS_S + (
            s.flight.sim.lockstep_timeout_s
            if embedded and s.flight.sim is not None and s.flight.sim.lockstep
            else 0.0
        )
        self.gain_planner = GainPlanner(s)
        self._gain_notes: dict[str, str] = {}
        self.plan = plan_mission(s, self._ref_shift(), 0.0)  # replaced at mission start
        self._offset_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._lost_at_end: dict[str, float] = {}
        self._offset_at_start: dict[str, float] = {}  # each clock's offset [ms] as the mission began
        # Telemetry read -> setpoint sent, per tick [s] (the benchmarks' figure).
        self.tick_latency_s: deque[float] = deque(maxlen=200_000)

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
                self._land_all()
            except KeyboardInterrupt:
                interrupted = True
                still = [v for v in self.vehicles if v.name in landing_targets(self._landing_view())]
                flying = ", ".join(self._last_seen(still)) or "none"
                self.log(f"quadlink fly: warning: interrupted again: still flying: {flying}")
                self._event(
                    None, f"interrupted while landing; still flying: {', '.join(v.name for v in still)}"
                )
            self.status.close()
            for v in self.vehicles:
                v.session.link.close()
        return self._result(completed, interrupted)

    def _prepare(self) -> None:
        s, f = self.s, self.s.flight
        self._compile_kernels()
        self.log(f"quadlink fly: {s.name}: {len(self.vehicles)} vehicles, waiting for their heartbeats")
        preflight.wait_heartbeats(self, f.connect_timeout_s)
        preflight.setup_streams(self, self._hz, f.preflight_timeout_s, need_home=f.world_frame == "gps")
        checks = preflight.read_parameters(self, s, f.preflight_timeout_s, self.known_hover)
        preflight.place_in_world(self, s, f.preflight_timeout_s, spawn_origins=self.embedded)
        lockstep = self.embedded and s.flight.sim is not None and s.flight.sim.lockstep
        delay = loop_delay_s(s, self._fleet_lag_s(), lockstep)
        for v in self.vehicles:
            assert v.profile is not None
            limits = Limits(
                s.limits.max_tilt_rad,
                s.limits.thrust_min_weight * v.profile.weight_n,
                min(s.limits.thrust_max_weight * v.profile.weight_n, v.profile.max_thrust_n),
            )
            gains, note = self.gain_planner.gains(v.cfg, v.session.autopilot, v.profile.weight_n, delay)
            self._log_gains(v, note)
            v.loop = OuterLoop(v.role, gains, limits, v.profile.weight_n)
            v.loop.warm_up()
        plan = self._preflight_plan()
        start = self._start_positions(plan)
        checks += flight_checks(self.vehicles, s, start, plan.reference, plan.frame_yaw_rad)
        failed = [c for c in checks if not c.ok]
        for c in checks:
            self.log(f"  {'PASS' if c.ok else 'FAIL'}  {c.name}: {c.detail}")
        if failed:
            raise FlightError(
                f"pre-flight: {len(failed)} check(s) failed, first: {failed[0].name}: {failed[0].detail}"
            )
        for v in self.vehicles:
            self.log_text(f"ql vehicle {v.index} {v.name} {v.role} sysid {v.session.sysid}")

    def _compile_kernels(self) -> None:
        """Compile (or load from the cache) the laws' kernels before any vehicle is answered:
        a cold compile takes tens of seconds, which a lockstep fleet would first wait out and
        then, timed out, run ahead through at its free-running speed."""
        started = time.monotonic()
        limits = Limits(self.s.limits.max_tilt_rad, 1.0, 20.0)
        g = self.s.gains
        slowed = replace(g, formation=replace(g.formation, adapt=g.formation.adapt * 0.5))
        for gains in (g, slowed):  # an adaptive rate other than 1 steps P by arrays: other kernels
            for role in ("leader", "follower"):
                OuterLoop(role, gains, limits, 10.0).warm_up()
        took = time.monotonic() - started
        if took > 2.0:
            self.log(f"quadlink fly: control kernels compiled in {took:.0f} s (cached for the next run)")

    def _start_positions(self, plan: MissionPlan) -> dict[str, np.ndarray]:
        pos = desired_positions(self.s, np.array([0.0]), plan.reference, plan.frame_yaw_rad)[0]
        return {v.name: pos[v.index] for v in self.vehicles}

    def _preflight_plan(self) -> MissionPlan:
        """The mission as it would start now, its slots in the frame the flight will use, so
        that the checks see what is flown."""
        a = self.leader.session.telemetry.attitude
        yaw = float(a.euler_enu_flu[2]) if a is not None else 0.0
        return plan_mission(self.s, self._ref_shift(), yaw)

    def _mission_plan(self) -> MissionPlan:
        """At mission start, from where every vehicle is: heading and joins."""
        lk = self.leader.kin
        assert lk is not None
        followers: list[Kinematics | None] = [None] * (len(self.vehicles) - 1)
        for v in self.vehicles[1:]:
            followers[self._slot(v)] = v.kin
        return plan_mission(self.s, self._ref_shift(), lk.yaw, lk, followers)

    def _ref_shift(self) -> np.ndarray:
        if self.s.flight.start == "takeoff":
            return np.array([0.0, 0.0, self.s.flight.takeoff_altitude_m])
        return np.zeros(3)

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
            # The mission starts in service(), in the same pass that reads the last accepted
            # COMMAND_ACK: the telemetry that came with it is the mission's first tick.
            self.wait_for(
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
                raise FlightError(f"{where(v)}: switching to offboard refused: {p.error}")
            self.log(f"quadlink fly: {v.name}: offboard refused ({p.error}): streaming again, then retrying")
            todo = [v for v, _ in refused]
            self._offboard = [(v, p) for v, p in self._offboard if p.ok]
        self.log("quadlink fly: every vehicle armed and in offboard: mission started")

    def _wait_for_stream(self) -> None:
        self.wait_for(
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
        newest = self.leader.fleet_time_s(lp.stamp_ms) * 1000.0
        self.t0_ms = newest if self.leader.session.new_position else newest + self._period_ms
        self.plan = self._mission_plan()
        self._ref_cache.clear()
        for v in self.vehicles:
            assert v.loop is not None
            v.loop.reset(airborne=self.s.flight.start == "takeoff")
            v.state = FLYING
            v.offboard_seen = False
            v.schedule.clear()
            v.bias.reset()
            if v.kin is not None and v.kin_stamp_ms >= 0:  # re-stamped on the mission clock
                v.kin.t = self._mission_time(v, v.kin_stamp_ms)
            # Lags measured while the fleet ran free (before our stream paced it) are not the
            # loop's: keep only the ones measured while streaming.
            if len(v.session.lag_samples) > 4:
                recent = list(v.session.lag_samples)[-4:]
                v.session.lag_samples.clear()
                v.session.lag_samples.extend(recent)
            self._log_world(v)
            self._offset_at_start[v.name] = v.clock_offset_ms
        self._log_plan()
        self.phase = MISSION

    def _log_world(self, v: FlightVehicle) -> None:
        """Where v is in the world and on the mission clock, and its thrust profile, exact to
        float64 (DEBUG_FLOAT_ARRAY carries float32: each value is logged as two), so that a
        replay rebuilds the same errors and a what-if the same setpoints."""
        assert v.profile is not None and self.t0_ms is not None
        origin = v.origin_enu if v.origin_enu is not None else np.zeros(3)
        join = self._join(v)
        head = self.plan.reference.heading
        heading = (
            [math.nan, math.nan, math.nan]
            if head is None or v is not self.leader
            else [head.start_rad, math.nan if head.end_rad is None else head.end_rad, head.rate_max]
        )
        values = [
            *origin,
            v.clock_offset_ms,
            self.t0_ms,
            v.profile.hover_throttle,
            v.profile.weight_n,
            *join.offset_enu_m,
            join.duration_s,
            *heading,
            *join.rate_enu_m_s,
            self.plan.frame_yaw_rad,
            1.0,  # frame_given: this log lays its slots out by frame_yaw_rad
        ]
        self.log_message(codec.world_record(v.index, self.t0_ms, values))

    def _log_plan(self) -> None:
        head = self.plan.reference.heading
        if head is not None:
            to = "held" if head.end_rad is None else f"turning to {math.degrees(head.end_rad):.0f} deg"
            self.log(
                f"  mission heading: {math.degrees(head.start_rad):.0f} deg (ENU yaw, the leader's), {to}"
            )
        for v in self.vehicles:
            j = self._join(v)
            if j.duration_s > 0.0:
                gap, speed = float(np.linalg.norm(j.offset_enu_m)), float(np.linalg.norm(j.rate_enu_m_s))
                self.log(
                    f"  {v.name}: joins its place from {gap:.2f} m and {speed:.2f} m/s off it "
                    f"in {j.duration_s:.1f} s"
                )

    def _join(self, v: FlightVehicle) -> Join:
        if v is self.leader:
            return self.plan.reference.join
        return self.plan.follower_join(self._slot(v))

    def _command_all(self, what: str, send: Any) -> None:
        pend = [(v, send(v)) for v in self.vehicles]
        self.wait_for(
            f"{what}: no answer", lambda: all(p.done for _, p in pend), self.s.flight.preflight_timeout_s
        )
        bad = [(v, p) for v, p in pend if not p.ok]
        if bad:
            v, p = bad[0]
            raise FlightError(f"{where(v)}: {what} refused: {p.error}")

    def _takeoff(self) -> None:
        alt = self.s.flight.takeoff_altitude_m
        if self.vehicles[0].session.autopilot != PX4:  # ArduPilot takes off in GUIDED
            self._command_all("switching to GUIDED", lambda v: v.session.set_offboard())
        self._taking_off = True
        self._command_all("take-off", lambda v: v.session.takeoff(alt))

        def up() -> bool:
            return all((p := v.world_position()) is not None and p[2] >= alt - 0.3 for v in self.vehicles)

        self.wait_for(f"take-off to {alt:g} m: not reached", up, self.s.flight.preflight_timeout_s + 60.0)
        self._taking_off = False

    # ------------------------------------------------------------------ the mission
    def _mission(self, duration: float) -> bool:
        while not self.stop_requested:
            self.pump(0.002)
            self.service()
            if self.mission_end_reason:
                self.log(f"quadlink fly: mission ended early: {self.mission_end_reason}")
                return False
            now = self._mission_now()
            if now is not None and now >= duration:
                return True
            if all(v.state == LOST for v in self.vehicles):
                self._event(None, "every vehicle lost: ending the mission")
                return False
        raise KeyboardInterrupt

    def _mission_now(self) -> float | None:
        if self.t0_ms is None:
            return None
        alive = [v for v in self.vehicles if v.state != LOST and v.kin is not None]
        if not alive:
            return None
        return max(v.kin.t for v in alive if v.kin is not None)

    def service(self) -> None:
        wall = time.monotonic()
        if (
            self.phase == STREAMING
            and len(self._offboard) == len(self.vehicles)
            and all(p.done for _, p in self._offboard)
        ):
            if self.s.attitude.identify and all(p.ok for _, p in self._offboard):
                self._begin_identification()
            else:
                self._start_mission()
        if self.phase == IDENTIFYING and self._identified():
            self._start_mission()
        for v in self.vehicles:
            if not v.session.new_position or v.session.telemetry.attitude is None:
                continue
            if self._should_wait_for_leader(v, wall):
                continue
            v.session.new_position = False
            v.pending_since = None
            self._on_telemetry(v)
        self._step_followers()
        # Errors and signals are logged after every setpoint of the pass has gone out: the
        # logging is not on any vehicle's telemetry-to-setpoint path.
        for args in self._to_record:
            self._record(*args)
        self._to_record.clear()
        if self.phase == MISSION:
            self._watch()
        self.status.maybe_draw()

    def _should_wait_for_leader(self, v: FlightVehicle, wall: float) -> bool:
        """A follower's tick waits (a few ms at most) for the leader's state of the same time."""
        if self.phase != MISSION or v.role == "leader" or v.state != FLYING or self.leader.state != FLYING:
            return False
        p, lp = v.session.telemetry.position, self.leader.session.telemetry.position
        if p is None or lp is None:
            return False
        # The same moment within a quarter period: clocks a millisecond apart (a stamp's
        # rounding, an offset following a drift) are not waited out; the leader's previous
        # report, a period behind, is
        if (
            self.leader.fleet_time_s(lp.stamp_ms)
            >= v.fleet_time_s(p.stamp_ms) - 0.25 * self._period_ms * 1e-3
        ):
            return False
        if v.pending_since is None:
            v.pending_since = wall
        return wall - v.pending_since < self._leader_wait_s

    def _on_telemetry(self, v: FlightVehicle) -> None:
        s = v.session
        p, a = s.telemetry.position, s.telemetry.attitude
        assert p is not None and a is not None
        if self.phase in (CONNECTING, STREAMING) or (
            self.phase == MISSION and self._same_moment_as_leader(v)
        ):
            self._estimate_clock_offset(v)
        t = self._mission_time(v, p.stamp_ms)
        origin = v.origin_enu if v.origin_enu is not None else np.zeros(3)
        accel = v.last_command.accel if v.last_command is not None and v.state == FLYING else np.zeros(3)
        v.kin_stamp_ms = p.stamp_ms
        bias = None
        if v.state == FLYING and math.isfinite(t) and v.role == "leader":
            bias = v.bias.update(t, p.vel_enu, v.schedule)
        v.kin = Kinematics(
            t,
            origin + p.pos_local_enu,
            p.vel_enu,
            float(a.euler_enu_flu[2]),
            float(a.euler_rates[2]),
            accel,
            None if bias is None else bias.copy(),
        )
        if self.phase == IDENTIFYING:
            self._maybe_timesync(v, p.stamp_ms)
            self._send_identification(v, p)
            return
        if self.phase in (CONNECTING, STREAMING) or (self.phase == MISSION and v.state == WAITING):
            self._maybe_timesync(v, p.stamp_ms)
            self._send_idle(v, p.stamp_ms)
            return
        if self.phase == MISSION and v.state == FLYING and self.t0_ms is not None:
            # TIMESYNC goes before the setpoint: a lockstep simulator reads up to the setpoint
            # that answers it; a request behind it would be read a period late, as delay.
            self._maybe_timesync(v, p.stamp_ms)
            self._control_tick(v, p.stamp_ms)

    # ------------------------------------------------------------------ identification
    def _begin_identification(self) -> None:
        """Every vehicle in offboard, hovering: measure each one's attitude response."""
        self.phase = IDENTIFYING
        self.log("quadlink fly: identifying each vehicle's attitude response (about 7 s, +-3 deg)")
        for v in self.vehicles:
            pos, a = v.world_position(), v.session.telemetry.attitude
            assert v.profile is not None and pos is not None and a is not None
            v.ident = Identification(v.profile.hover_throttle, float(pos[2]), float(a.euler_enu_flu[2]))

    def _send_identification(self, v: FlightVehicle, p: Any) -> None:
        a, pos = v.session.telemetry.attitude, v.world_position()
        if v.ident is None or a is None or pos is None:
            return
        t = p.stamp_ms * 1e-3
        if v.ident.done(t):  # hold level at hover until every vehicle is done
            eta, thrust = np.array([0.0, 0.0, v.ident.yaw_rad]), v.ident.hover_throttle
        else:
            eta, thrust = v.ident.step(t, a.euler_enu_flu, float(pos[2]), float(p.vel_enu[2]))
        if v.ident.problem:
            raise FlightError(f"{where(v)}: identification stopped: {v.ident.problem}")
        v.session.link.send(codec.attitude_target(v.session.sysid, p.stamp_ms, eta, thrust))

    def _identified(self) -> bool:
        """Once every vehicle's test is over: fit, log, and derive the gains from the fits."""
        if not all(
            v.ident is not None and v.ident.t0_s is not None and v.ident.done((v.kin_stamp_ms or 0) * 1e-3)
            for v in self.vehicles
        ):
            return False
        s = self.s
        lockstep = self.embedded and s.flight.sim is not None and s.flight.sim.lockstep
        for v in self.vehicles:
            assert v.ident is not None and v.profile is not None and v.loop is not None
            model, what = v.ident.model()
            if model is None:
                self.log(f"  {v.name}: identification: {what}: flying the configured response")
                self._event(v, f"identification failed ({what})")
                continue
            v.identified = model
            self.log(f"  {v.name}: identified {what}")
            self.log_text(
                f"ql {v.name}: ident {model.dead_time_s * 1e3:.0f} ms {model.time_constant_s:.3f} s"[:50]
            )
            response = self.gain_planner.response(v.cfg, v.session.autopilot)
            response = replace(response, attitude=model)
            delay = loop_delay_s(s, self._fleet_lag_s(), lockstep)
            gains, note = self.gain_planner.gains(
                v.cfg, v.session.autopilot, v.profile.weight_n, delay, response
            )
            self._log_gains(v, note)
            v.loop = OuterLoop(v.role, gains, v.loop.limits, v.profile.weight_n)
        return True

    def _fleet_lag_s(self) -> float | None:
        """The worst TIMESYNC loop lag of the fleet: one link delay for the gain rule, so that
        vehicles alike get one gain set (their followers are stepped in one kernel call)."""
        lags = [v.session.lag_s for v in self.vehicles if v.session.lag_s is not None]
        return max(lags) if lags else None

    def _log_gains(self, v: FlightVehicle, note: str) -> None:
        """Each vehicle's gains, said once for the vehicles that share them."""
        if note not in self._gain_notes:
            self._gain_notes[note] = v.name
            self.log(f"  {v.name}: {note}")
        else:
            self.log(f"  {v.name}: gains as {self._gain_notes[note]}'s")

    def _mission_time(self, v: FlightVehicle, stamp_ms: int) -> float:
        if self.t0_ms is None:
            return -math.inf
        return v.fleet_time_s(stamp_ms) - self.t0_ms * 1e-3

    def _same_moment_as_leader(self, v: FlightVehicle) -> bool:
        """Whether v's newest stamp and the leader's are a sample of their clocks' offset in
        the mission: both flying (a lost or rebooted leader drags nothing), arrived together,
        and near the offset held."""
        lead = self.leader
        if v is lead or v.state != FLYING or lead.state != FLYING or lead.session.rebooted:
            return False
        p, lp = v.session.telemetry.position, lead.session.telemetry.position
        if p is None or lp is None or v.session.rebooted:
            return False
        if abs(v.session.telemetry.position_wall - lead.session.telemetry.position_wall) > OFFSET_TOGETHER_S:
            return False
        return abs(p.stamp_ms - lp.stamp_ms - v.clock_offset_ms) <= OFFSET_NEAR_PERIODS * self._period_ms

    def _estimate_clock_offset(self, v: FlightVehicle) -> None:
        """Its clock against the leader's, from stamps arriving together (median: robust to
        jitter and to one bad sample). Before the mission from every pair; in it from pairs
        that are the same moment (``_same_moment_as_leader``), so that drift is followed."""
        lp = self.leader.session.telemetry.position
        p = v.session.telemetry.position
        if v is self.leader or lp is None or p is None:
            return
        v.offset_samples.append(float(p.stamp_ms - lp.stamp_ms))
        del v.offset_samples[:-OFFSET_SAMPLES]
        v.clock_offset_ms = float(np.median(v.offset_samples))

    def _send_idle(self, v: FlightVehicle, stamp_ms: int) -> None:
        """Before the mission, every telemetry is answered (PX4 takes OFFBOARD only from a
        running stream; a lockstep simulator paces itself by the answers): level at the
        current heading, idle thrust on the ground, hover thrust in the air (after a take-off)
        so that the switch to offboard is seamless. Never to a vehicle someone else armed,
        nor during an ArduPilot take-off (GUIDED would take the setpoint over the climb)."""
        s = v.session
        a = s.telemetry.attitude
        assert a is not None
        if (s.armed and self.phase == CONNECTING) or (self._taking_off and s.autopilot != PX4):
            return
        airborne = s.telemetry.landed_state == mav.MAV_LANDED_STATE_IN_AIR and s.armed
        thrust = v.profile.hover_throttle if airborne and v.profile is not None else 0.0
        s.link.send(
            codec.attitude_target(s.sysid, stamp_ms, np.array([0.0, 0.0, a.euler_enu_flu[2]]), thrust)
        )
        if stamp_ms - v.stream_last_ms > 400 or v.stream_first_ms < 0:
            v.stream_first_ms = stamp_ms  # a new stream: PX4 wants one unbroken for > 1 s
        v.stream_last_ms = stamp_ms

    def _control_tick(self, v: FlightVehicle, stamp_ms: int) -> None:
        """The leader steps now; a follower joins the pass's batch (``_step_followers``)."""
        assert v.kin is not None and v.loop is not None
        s = self.s
        lag = v.session.lag_s
        if lag is not None:
            v.lags.append(lag)
        horizon = (lag or 0.0) if s.flight.prediction else 0.0
        t_act = v.kin.t + horizon
        state = v.kin.predicted(t_act, v.schedule)
        ref = self._ref(t_act)
        if v.role == "leader":
            pos_d = ref.pos[0] + self._ref_shift()
            cmd = v.loop.leader_step(t_act, state, pos_d, ref.vel[0], float(ref.yaw[0]))
            self._finish_tick(v, stamp_ms, t_act, horizon, cmd)
            return
        leader = self._leader_at(t_act)
        if leader is None:
            return
        leader = replace(leader, yaw=self.plan.frame_yaw_rad, yaw_rate=0.0)  # the slots' frame
        d, dd = self._offsets(t_act)
        slot = self._slot(v)
        state = joining(state, self.plan.follower_join(slot), t_act)
        tick = FollowerTick(v.loop, t_act, state, leader, d[0, slot], dd[0, slot], float(ref.yaw[0]))
        self._follower_batch.append((v, stamp_ms, horizon, tick))

    def _step_followers(self) -> None:
        if not self._follower_batch:
            return
        batch, self._follower_batch = self._follower_batch, []
        for (v, stamp_ms, horizon, tick), cmd in zip(
            batch, followers_step([b[3] for b in batch]), strict=True
        ):
            self._finish_tick(v, stamp_ms, tick.t, horizon, cmd)

    def _finish_tick(self, v: FlightVehicle, stamp_ms: int, t_act: float, horizon: float, cmd: Any) -> None:
        assert v.profile is not None
        if self._fenced(v):
            return
        thrust = v.profile.normalized(cmd.thrust_n) if math.isfinite(cmd.thrust_n) else math.nan
        problem = setpoint_problem(cmd.eta_d, thrust, self.s.limits.max_tilt_rad)
        if problem:
            self._refuse_setpoint(v, stamp_ms, problem)
            return
        v.session.link.send(codec.attitude_target(v.session.sysid, stamp_ms, cmd.eta_d, thrust))
        self.tick_latency_s.append(time.monotonic() - v.session.telemetry.position_wall)
        v.last_command, v.last_thrust_norm = cmd, thrust
        v.schedule.append((t_act, cmd.accel))
        v.ticks += 1
        v.clamps += int(cmd.flags != 0)
        self._to_record.append((v, cmd, horizon, thrust, stamp_ms))

    def _refuse_setpoint(self, v: FlightVehicle, stamp_ms: int, problem: str) -> None:
        """The last line: a bad command is never sent. Level at hover thrust instead, and the
        flight's failsafe (hold, then land)."""
        assert v.profile is not None
        a = v.session.telemetry.attitude
        yaw = float(a.euler_enu_flu[2]) if a is not None else 0.0
        level = np.array([0.0, 0.0, yaw if math.isfinite(yaw) else 0.0])
        v.session.link.send(codec.attitude_target(v.session.sysid, stamp_ms, level, v.profile.hover_throttle))
        self._event(v, f"{problem} not sent: level at hover thrust, holding")
        self._hold_then_land(v)

    def _hold_then_land(self, v: FlightVehicle) -> None:
        if v.state in (FLYING, WAITING):
            self._hold(v)
            now = self._mission_now() or 0.0
            v.land_at_s = now + self.s.flight.hold_s

    def _ref(self, t: float) -> Any:
        """The reference at mission time t, cached: a fleet's ticks share their stamps."""
        hit = self._ref_cache.get(t)
        if hit is None:
            if len(self._ref_cache) > 64:
                self._ref_cache.clear()
            hit = self._ref_cache[t] = self.plan.reference(np.array([t]))
        return hit

    def _offsets(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        hit = self._offset_cache.get(t)
        if hit is None:
            if len(self._offset_cache) > 64:
                self._offset_cache.clear()
            hit = self._offset_cache[t] = self.s.formation.offsets(np.array([t]))
        return hit

    def _slot(self, v: FlightVehicle) -> int:
        return v.index - 1  # followers are in formation-slot order after the leader

    def _leader_at(self, t: float) -> Kinematics | None:
        """The leader predicted to t; the followers of one stamp share it."""
        k = self.leader.kin
        if k is None:
            return None
        key = (k.t, t)
        if self._leader_cache is None or self._leader_cache[0] != key:
            self._leader_cache = (key, k.predicted(t, self.leader.schedule))
        return self._leader_cache[1]

    def _record(self, v: FlightVehicle, cmd: Any, horizon: float, thrust: float, stamp_ms: int) -> None:
        """The tick's reported state (errors come from these after the flight: ``record``),
        and the signals, with the position the tick aimed at (the log's own reference)."""
        assert v.kin is not None
        k = v.kin
        a = v.session.telemetry.attitude
        assert a is not None
        att_err = v.last_command.eta_d - a.euler_enu_flu if v.last_command is not None else np.zeros(3)
        att_err[2] = (att_err[2] + math.pi) % (2 * math.pi) - math.pi
        track = self.tracks[v.index]
        track.add(k.t, k.pos, k.vel, k.yaw, v.tilt_rad(), cmd.flags, att_err)
        desired = self._desired(v, k)
        track.last_err = desired - k.pos
        if self.s.flight.signals:
            values = np.concatenate(
                [
                    [k.t],
                    cmd.e,
                    cmd.e_dot,
                    cmd.integral,
                    cmd.residual,
                    cmd.v,
                    [cmd.thrust_n],
                    cmd.eta_d,
                    [thrust, cmd.flags, horizon],
                    k.pos,
                    desired,
                    [horizon - float(np.float32(horizon))],
                ]
            )
            self.log_message(codec.signals(v.index, stamp_ms, values))

    def _desired(self, v: FlightVehicle, k: Kinematics) -> np.ndarray:
        """Where v should be at its telemetry's time: the reference, or its slot around the
        leader's newest state carried to that time."""
        if v.role == "leader":
            return np.asarray(self._ref(k.t).pos[0] + self._ref_shift())
        lk = self._leader_at(k.t)
        if lk is None:
            return np.full(3, math.nan)
        off = self._offsets(k.t)[0][0, self._slot(v)]
        join, _ = self.plan.follower_join(self._slot(v)).at(np.array([k.t]))
        return lk.pos + offsets_in_world(off, self.plan.frame_yaw_rad) + join[0]

    def _maybe_timesync(self, v: FlightVehicle, stamp_ms: int) -> None:
        due = self._next_timesync.get(v.index, -math.inf)
        if stamp_ms >= due:
            v.session.timesync(stamp_ms)
            self._next_timesync[v.index] = stamp_ms + 1000.0 / self.s.flight.timesync_hz

    # ------------------------------------------------------------------ failsafes
    def _watch(self) -> None:
        now = self._mission_now()
        # Once per control period of mission time: the checks read telemetry, and nothing
        # new has arrived between two passes of the same period. A fleet gone silent stops
        # mission time with it: then once a period of the loop's own clock, or its loss would
        # never be judged (a killed simulator left the loop waiting for ever).
        period = 1.0 / self.s.rates.outer_hz
        silent = self.alive_s - max(x.rx_alive_s for x in self.vehicles)
        stalled = silent > self.s.flight.telemetry_timeout_s and self.alive_s >= self._next_watch_alive
        if now is None or (now < self._next_watch_t and not stalled):
            return
        self._next_watch_t = now + 0.5 * period
        self._next_watch_alive = self.alive_s + period
        f = self.s.flight
        for v in self.vehicles:
            self._watch_trust(v)
            self._watch_link(v, now, f.telemetry_timeout_s)
            self._watch_mode(v)
            self._watch_divergence(v)
            if v.land_at_s is not None and now >= v.land_at_s and v.state == HOLDING:
                v.land_at_s = None
                self._land(v)
        self._watch_leader(now)
        self._watch_separation(now)
        self._watch_tolerance(now)

    def _watch_trust(self, v: FlightVehicle) -> None:
        """What the session refused becomes events; a reboot mid-mission releases the vehicle
        and tells it to land (its clock, its origin and its mode are new)."""
        s = v.session
        while s.alerts:
            what = s.alerts.popleft()
            self._event(v, what, fails=not what.startswith("refused"))
        if s.position_reboots > v.rebased and s.positions_since_reboot > 0:
            v.rebased = s.position_reboots  # the newest position is the new timeline's
            self._rebase_clock(v)
        if s.rebooted and not v.reboot_handled:
            v.reboot_handled = True
            if v.taken_over:
                self._event(v, f"rebooted mid-mission (a pilot's, {v.state}): left alone")
            elif v.state not in (LANDING, LANDED):
                self._event(v, f"rebooted mid-mission (was {v.state}): released, told to land")
                self._land(v)

    def _rebase_clock(self, v: FlightVehicle) -> None:
        """A rebooted vehicle's clock starts again near 0: its offset is set so that its newest
        stamp is the fleet's newest time (its mission time goes on, rather than thousands of
        seconds back, which the loss watch would read as silence)."""
        p = v.session.telemetry.position
        others = [
            x.fleet_time_s(x.session.telemetry.position.stamp_ms)
            for x in self.vehicles
            if x is not v and x.state != LOST and x.session.telemetry.position is not None
        ]
        if p is None or not others:
            return
        v.offset_samples.clear()
        v.clock_offset_ms = p.stamp_ms - max(others) * 1000.0

    def _watch_divergence(self, v: FlightVehicle) -> None:
        if v.state != FLYING or v.kin is None:
            return
        err = self.tracks[v.index].last_err
        error = float(np.linalg.norm(err)) if err is not None else math.nan
        why = divergence(v.kin.pos, v.kin.vel, error, self._bounds)
        if why:
            self._event(v, f"diverging: {why}: holding, then landing")
            self._hold_then_land(v)

    def _watch_tolerance(self, now: float) -> None:
        for v in self.vehicles:
            err = self.tracks[v.index].last_err
            if v.state != FLYING or err is None:
                continue
            if v.watch is None:
                v.watch = watch_for(self.s, v.role)
            what = v.watch.update(now, float(np.linalg.norm(err)))
            if what is not None:
                self._event(v, what)

    def _watch_link(self, v: FlightVehicle, now: float, timeout: float) -> None:
        if v.kin is None or not math.isfinite(v.kin.t) or v.state == LANDED:
            return
        # The newest telemetry received, ticked on or not (a follower's tick may be waiting a
        # few ms for the leader's of the same time): its age, on the fleet's clock.
        p = v.session.telemetry.position
        newest = self._mission_time(v, p.stamp_ms) if p is not None else v.kin.t
        age = now - max(v.kin.t, newest)
        # ... and on the loop's own clock when the whole fleet is silent: a fleet that died
        # (or a network gone) stops the vehicles' clocks with it, so vehicle time cannot tell
        silent = self.alive_s - max(x.rx_alive_s for x in self.vehicles)
        if silent > max(timeout, self._wall_loss_s):
            age = max(age, silent)
        if v.state != LOST and age > timeout:
            v.state, v.lost_at_s = LOST, now
            self._event(v, f"lost: no telemetry for {age:.2f} s: no more setpoints")
        elif v.state == LOST and age < timeout:
            # Decide on a heartbeat sent after the link came back: the last one before the
            # loss still says OFFBOARD, while the autopilot's own failsafe has long taken it.
            hb = v.session.heartbeat
            if v.back_wall is None:
                v.back_wall = time.monotonic()
                # Ask for one now rather than wait up to a second for the next: a short
                # dropout can still be resumed before the autopilot's own loss timeout.
                v.session.request_message(mav.MAVLINK_MSG_ID_HEARTBEAT)
            if hb is None or hb.wall <= v.back_wall:
                return
            v.back_wall = None
            gone = now - (v.lost_at_s or now)
            if v.taken_over:  # a pilot's, whatever it is in now: never commanded
                v.state = RELEASED
                self._event(
                    v, f"link back after {gone:.1f} s, in {v.session.mode_name}: a pilot's, left alone"
                )
            elif v.session.in_offboard and self.leader_lost_at is None and not self.mission_end_reason:
                self._resume(v, f"link back after {gone:.1f} s, still in {v.session.mode_name}: resumed")
            elif v is self.leader or self.leader_lost_at is not None:
                # The formation is failing safe over the leader's loss: it has nothing to
                # come back to, and is not left hovering in its autopilot's hold meanwhile
                self._land(v)
                self._event(
                    v, f"link back after {gone:.1f} s, in {v.session.mode_name}: released, told to land"
                )
            else:
                v.state = RELEASED  # its own failsafe took it: still ours to land at the end
                self._event(v, f"link back after {gone:.1f} s, in {v.session.mode_name}: released")

    def _resume(self, v: FlightVehicle, why: str) -> None:
        assert v.loop is not None
        v.loop.reset(airborne=True)  # (re)entering offboard: integrators start again
        v.schedule.clear()
        v.bias.reset()
        v.state = FLYING
        self._event(v, f"{why} (integrators reset)")

    def _watch_mode(self, v: FlightVehicle) -> None:
        s = v.session
        if v.state == FLYING and s.in_offboard:
            v.offboard_seen = True  # the heartbeat has caught up with the accepted mode switch
        if v.state == FLYING and v.offboard_seen and s.left_offboard:
            v.state, v.taken_over = RELEASED, True
            self._event(v, f"left offboard (now {s.mode_name}): released, not fought")

    def _watch_leader(self, now: float) -> None:
        if self.leader.state == FLYING or self.leader_lost_at is not None:
            if self.leader_lost_at is not None:
                self._leader_lost_followup(now)
            return
        self.leader_lost_at = now
        action = self.s.flight.leader_lost
        for v in self.vehicles[1:]:
            if v.state == FLYING:
                self._hold(v) if action != "land" else self._land(v)
        self._event(
            self.leader, f"leader {self.leader.state}: followers {'land' if action == 'land' else 'hold'}"
        )

    def _leader_lost_followup(self, now: float) -> None:
        assert self.leader_lost_at is not None
        if (
            self.s.flight.leader_lost == "hold_then_land"
            and now - self.leader_lost_at >= self.s.flight.hold_s
        ):
            for v in self.vehicles[1:]:
                if v.state == HOLDING:
                    self._land(v)
            if not self.mission_end_reason:
                self.mission_end_reason = (
                    f"leader {self.leader.state}: followers held {self.s.flight.hold_s:g} s, landing"
                )

    def _watch_separation(self, now: float) -> None:
        """Every vehicle, a lost one where it may have drifted to since its last report."""
        seen = [v for v in self.vehicles if v.kin is not None and v.state not in (LANDED,)]
        if len(seen) < 2:
            return
        pos = np.array(
            [
                predicted(v.kin.pos, v.kin.vel, now - v.kin.t) if v.state == LOST else v.kin.pos
                for v in seen
                if v.kin is not None
            ]
        )
        gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
        gaps[np.diag_indices(len(seen))] = np.inf
        limit = self.s.limits.min_separation_m
        i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
        gap = float(gaps[i, j])
        if gap >= limit:
            return
        a, b = seen[min(i, j)], seen[max(i, j)]
        for v in self.vehicles:
            if v.state == FLYING:
                self._hold(v)
        self._event(a, f"{a.name} and {b.name} {gap:.2f} m apart (minimum {limit:g} m): formation holds")
        self.mission_end_reason = "separation"

    def _fenced(self, v: FlightVehicle) -> bool:
        lo, hi = self.s.limits.geofence_min_enu_m, self.s.limits.geofence_max_enu_m
        if lo is None or hi is None or v.kin is None:
            return False
        if np.all(v.kin.pos >= lo) and np.all(v.kin.pos <= hi):
            return False
        self._hold(v)
        where = ", ".join(f"{c:.1f}" for c in v.kin.pos)
        self._event(v, f"outside the geofence at [{where}]: no setpoint sent, holding")
        return True

    def _hold(self, v: FlightVehicle) -> None:
        v.state = HOLDING
        if v.session.autopilot == PX4:
            v.session.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
        else:
            v.session.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)

    def _land(self, v: FlightVehicle) -> None:
        if v.taken_over:  # the last guard: a vehicle a pilot took is never commanded
            return
        v.state = LANDING
        v.session.land()

    def _event(self, v: FlightVehicle | None, what: str, fails: bool = True) -> None:
        now = self._mission_now()
        t = now if now is not None else math.nan
        name = v.name if v is not None else "fleet"
        self.events.append(Event(t, name, what, fails, self.alive_s))
        self.status.note(f"t = {t:6.2f} s  {name}: {what}")
        self.log_text(f"ql {name}: {what}"[:50], mav.MAV_SEVERITY_WARNING)

    # ------------------------------------------------------------------ the end
    def _land_all(self) -> None:
        """Every vehicle quadlink armed and no pilot took over is told to land, lost or not,
        and told again every LAND_RETRY_S until its heartbeats say disarmed (a link that
        comes back hears it at once), for disarm_timeout_s at most; vehicles lost all along are
        waited for LOST_LAND_WAIT_S only. The exit names whoever was last seen flying."""
        self.phase = ENDING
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
            for v in self.vehicles:
                if (
                    v.name in landing_targets(self._landing_view())
                    and now - sent.get(v.name, -1e9) >= LAND_RETRY_S
                ):
                    sent[v.name] = now
                    self._land(v)
            return landing_done(self._landing_view(), now - started, LOST_LAND_WAIT_S)

        finished = done()  # every target told once before anything can interrupt the wait
        self.log(f"quadlink fly: landing {len(targets)} vehicle(s), waiting for them to disarm")
        with contextlib.suppress(FlightError):  # the wait's end is reported just below
            if not finished:
                self.wait_for("landing", done, self.s.flight.disarm_timeout_s, poll_s=0.01)
        for v in self.vehicles:
            if v.session.confirmed_disarmed and v.armed_by_us:
                v.state = LANDED
        still = [v for v in self.vehicles if v.name in landing_targets(self._landing_view())]
        if still:
            self._event(None, f"still flying at exit (last seen armed): {', '.join(self._last_seen(still))}")

    def _landing_view(self) -> list[Landing]:
        # Lost is silence on the loop's own clock, not the state: telling a lost vehicle to
        # land makes it LANDING, and a fleet that died must not then be waited for as if it
        # could answer (a killed simulator held the exit for the whole disarm timeout)
        quiet = max(self.s.flight.telemetry_timeout_s, self._wall_loss_s)
        return [
            Landing(
                v.name,
                v.armed_by_us,
                v.taken_over,
                v.session.confirmed_disarmed,
                self._still_lost(v) or self.alive_s - v.rx_alive_s > quiet,
            )
            for v in self.vehicles
        ]

    def _still_lost(self, v: FlightVehicle) -> bool:
        silent_since = self._lost_at_end.get(v.name)
        return v.state == LOST or (silent_since is not None and v.rx_alive_s == silent_since)

    def _last_seen(self, vehicles: list[FlightVehicle]) -> list[str]:
        out = []
        for v in vehicles:
            pos = v.world_position()
            where = "?" if pos is None else f"{pos[2]:.1f} m up"
            ago = self.alive_s - v.rx_alive_s
            out.append(f"{v.name} ({where}, {ago:.1f} s ago)")
        return out

    def _scenario_offset_s(self) -> float:
        """An embedded fleet starts its disturbances when every vehicle is offboard; the
        mission clock starts at the first telemetry after the last accepted mode switch. They
        agree unless a lost COMMAND_ACK made us retry: then the events move by the gap."""
        t0 = self.leader.session.scenario_t0_ms
        if not self.embedded or t0 is None or self.t0_ms is None:
            return 0.0
        return round((self.leader.fleet_time_s(t0) * 1000.0 - self.t0_ms) / 1000.0, 3)

    def _result(self, completed: bool, interrupted: bool) -> FlightResult:
        names = [v.name for v in self.vehicles]
        roles = [v.role for v in self.vehicles]
        delays = {v.name: (float(np.median(v.lags)) * 1000.0 if v.lags else None) for v in self.vehicles}
        extra = {
            "flown": "mavlink",
            "completed": completed,
            "interrupted": interrupted,
            "events": [
                {"t_s": e.t_mission_s, "vehicle": e.vehicle, "what": e.what, "loop_s": e.loop_s}
                for e in self.events
            ],
            "loop_delay_ms": delays,
            "prediction": self.s.flight.prediction,
            "vehicles_lost": sorted({e.vehicle for e in self.events if e.what.startswith("lost")}),
            "tick_latency_ms": _percentiles(self.tick_latency_s),
            # each clock against the leader's [ms]: as the mission began and as it ended (drift)
            "clock_offset_ms": {
                v.name: {"start": self._offset_at_start.get(v.name), "end": v.clock_offset_ms}
                for v in self.vehicles
            },
        }
        offset = self._scenario_offset_s()
        extra["scenario_clock_offset_s"] = offset
        joins = [self._join(v) for v in self.vehicles]
        doc = metrics_document(
            self.s,
            names,
            roles,
            self.tracks,
            extra,
            offset,
            self._ref_shift(),
            None,
            self.plan.reference,
            joins,
            self.plan.frame_yaw_rad,
        )
        diverged = any(
            max(v.get("max_abs_m", [0.0])) > self.s.metrics.diverge_error_m for v in doc["vehicles"].values()
        )
        doc["diverged"] = diverged
        for v in self.vehicles:  # a steady mean hides a limit cycle: the tilt-limit share does not
            what = oscillating_from(doc["vehicles"].get(v.name, {}), self.s.limits.tilt_limit_share)
            if what is not None:
                self.events.append(Event(doc["duration_s"], v.name, what))
                doc["events"].append({"t_s": doc["duration_s"], "vehicle": v.name, "what": what})
        doc["identified"] = {
            v.name: {"dead_time_s": v.identified.dead_time_s, "time_constant_s": v.identified.time_constant_s}
            for v in self.vehicles
            if v.identified is not None
        }
        doc["gains_flown"] = {
            v.name: _gains_doc(v.loop.gains, v.role) for v in self.vehicles if v.loop is not None
        }
        doc["verdict"] = failure_line([(e.vehicle, e.what) for e in self.events if e.fails])
        doc["refused"] = {v.name: dict(v.session.refused) for v in self.vehicles if v.session.refused}
        # What each link could not decode (bad CRC, truncated, unknown id): noise on the wire,
        # counted, never a failure by itself.
        doc["links"] = {v.name: _link_doc(v.session.link) for v in self.vehicles}
        ok = completed and not interrupted and not diverged and not any(e.fails for e in self.events)
        return FlightResult(doc, self.events, completed, interrupted, ok, str(self.tlog.path), delays)


def _link_doc(link: Link) -> dict[str, int]:
    return {"received": link.received, "bad": link.bad, "sent": link.sent, "send_errors": link.send_errors}


def _gains_doc(g: GainSet, role: str) -> dict[str, list[float]]:
    """The gains a vehicle flew (``gains: auto`` derives them per vehicle)."""
    if role == "leader":
        p = g.position
        return {"lambda": list(p.lam), "sigma": list(p.sigma), "ks": list(p.ks), "beta": list(p.beta)}
    f = g.formation
    return {"mu": list(f.mu), "k": list(f.k), "c": list(f.c), "eps": list(f.eps), "adapt": list(f.adapt)}


def _percentiles(samples: deque[float]) -> dict[str, float | int | None]:
    if not samples:
        return {"median": None, "p99": None, "max": None, "ticks": 0}
    x = np.array(samples) * 1000.0
    return {
        "median": float(np.median(x)),
        "p99": float(np.percentile(x, 99)),
        "max": float(x.max()),
        "ticks": int(x.size),
    }
