"""Telemetry -> setpoint (DESIGN.md s3): every vehicle's telemetry of one pass of the flight
loop, answered as the tick planner says (``tick``).

A new LOCAL_POSITION_NED samples the vehicle's clock (``clock``), becomes its state on the
mission clock (``Kinematics``), and is answered: by the identification's step, by an idle
setpoint before the mission, or by a control tick. The leader steps its RISE at once; the
followers of a pass are batched and stepped in one kernel call (``control.followers_step``).
Each command is checked before it leaves: outside the geofence nothing is sent and the vehicle
is held, a bad command (``failsafe.setpoint_problem``) is replaced by a level setpoint at hover
thrust and the vehicle held, then landed. What the tick saw and sent is recorded after every
setpoint of the pass has gone out.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.model.formation import offsets_in_world

from ..mavlink import codec, mav
from ..mavlink.session import PX4
from .clock import FleetClock, add_offset_sample
from .control import FollowerTick, Kinematics, followers_step, joining
from .failsafe import refused_setpoint, setpoint_problem
from .identifying import InFlightIdentification
from .io import FlightIO
from .plan import MissionPlan, ref_shift
from .record import Track
from .states import FLYING
from .tick import (
    CONNECTING,
    CONTROL,
    IDENTIFY,
    IDLE,
    LEADER_WAIT_S,
    MISSION,
    STREAMING,
    answer,
    idle_thrust,
    stream_window,
    timesync_due,
    waits_for_leader,
)
from .tick import horizon as tick_horizon
from .vehicle import FlightVehicle
from .watch import Watch

CACHE_SIZE = 64  # references and slots of this many stamps are kept: a fleet's ticks share them


class Setpoints:
    def __init__(
        self,
        s: Scenario,
        vehicles: list[FlightVehicle],
        io: FlightIO,
        watch: Watch,
        tracks: list[Track],
        plan: MissionPlan,
        clock: FleetClock,
        identification: InFlightIdentification,
        leader_wait_s: float = LEADER_WAIT_S,
    ) -> None:
        self.s = s
        self.vehicles = vehicles
        self.leader = vehicles[0]
        self.io = io
        self.watch = watch
        self.tracks = tracks
        self.clock = clock
        self.identification = identification
        self.leader_wait_s = leader_wait_s
        self.next_timesync: dict[int, float] = {}  # by vehicle index: the stamp its next is due at
        self.plan = plan  # replaced at mission start (``start``)
        self._leader_cache: tuple[tuple[float, float], Kinematics] | None = None
        self._to_record: list[tuple[FlightVehicle, Any, float, float, int]] = []
        self._follower_batch: list[tuple[FlightVehicle, int, float, FollowerTick]] = []
        self._ref_cache: dict[float, Any] = {}
        self._offset_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        # Telemetry read -> setpoint sent, per tick [s] (the benchmarks' figure).
        self.tick_latency_s: deque[float] = deque(maxlen=200_000)

    def start(self, plan: MissionPlan) -> None:
        """Fly plan from here on (its reference is new: nothing cached of the last one)."""
        self.plan = plan
        self._ref_cache.clear()

    # ------------------------------------------------------------------ telemetry in
    def waits_for_leader(self, v: FlightVehicle, wall: float, phase: str) -> bool:
        """A follower's tick waits (a few ms at most) for the leader's state of the same time."""
        if phase != MISSION or v.role == "leader" or v.state != FLYING or self.leader.state != FLYING:
            return False
        p, lp = v.session.telemetry.position, self.leader.session.telemetry.position
        if p is None or lp is None:
            return False
        t, leader_t = v.fleet_time_s(p.stamp_ms), self.leader.fleet_time_s(lp.stamp_ms)
        wait, v.pending_since = waits_for_leader(
            t, leader_t, self.clock.period_ms, v.pending_since, wall, self.leader_wait_s
        )
        return wait

    def on_telemetry(self, v: FlightVehicle, phase: str, taking_off: bool) -> None:
        """v's new telemetry: its clock, its state (``Kinematics``, mission time), and the
        answer the tick planner gives it in this phase (``tick.answer``)."""
        s = v.session
        p, a = s.telemetry.position, s.telemetry.attitude
        assert p is not None and a is not None
        if phase in (CONNECTING, STREAMING) or (phase == MISSION and self._same_moment_as_leader(v)):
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
        kind = answer(phase, v.state, self.clock.t0_ms is not None)
        if kind == IDENTIFY:
            self._maybe_timesync(v, p.stamp_ms)
            self.identification.send(v, p)
        elif kind == IDLE:
            self._maybe_timesync(v, p.stamp_ms)
            self.send_idle(v, p.stamp_ms, phase == CONNECTING, taking_off)
        elif kind == CONTROL:
            # TIMESYNC goes before the setpoint: a lockstep simulator reads up to the setpoint
            # that answers it; a request behind it would be read a period late, as delay.
            self._maybe_timesync(v, p.stamp_ms)
            self.control_tick(v, p.stamp_ms)

    def _maybe_timesync(self, v: FlightVehicle, stamp_ms: int) -> None:
        due = timesync_due(stamp_ms, self.next_timesync.get(v.index, -math.inf), self.s.flight.timesync_hz)
        if due is not None:
            v.session.timesync(stamp_ms)
            self.next_timesync[v.index] = due

    # ------------------------------------------------------------------ the fleet's clock
    def _mission_time(self, v: FlightVehicle, stamp_ms: int) -> float:
        return self.clock.mission_time(stamp_ms, v.clock_offset_ms)

    def _same_moment_as_leader(self, v: FlightVehicle) -> bool:
        """Whether v's newest stamp and the leader's are a sample of their clocks' offset in
        the mission: both flying (a lost or rebooted leader drags nothing), arrived together,
        and near the offset held (``FleetClock.same_moment``)."""
        lead = self.leader
        if v is lead or v.state != FLYING or lead.state != FLYING or lead.session.rebooted:
            return False
        p, lp = v.session.telemetry.position, lead.session.telemetry.position
        if p is None or lp is None or v.session.rebooted:
            return False
        t, lt = v.session.telemetry, lead.session.telemetry
        return self.clock.same_moment(
            p.stamp_ms, t.position_wall, lp.stamp_ms, lt.position_wall, v.clock_offset_ms
        )

    def _estimate_clock_offset(self, v: FlightVehicle) -> None:
        """Its clock against the leader's, from stamps arriving together. Before the mission
        from every pair; in it from pairs that are the same moment (``_same_moment_as_leader``),
        so that drift is followed."""
        lp = self.leader.session.telemetry.position
        p = v.session.telemetry.position
        if v is self.leader or lp is None or p is None:
            return
        v.clock_offset_ms = add_offset_sample(v.offset_samples, float(p.stamp_ms - lp.stamp_ms))

    # ------------------------------------------------------------------ before the mission
    def send_idle(self, v: FlightVehicle, stamp_ms: int, connecting: bool, taking_off: bool) -> None:
        """Before the mission, every telemetry is answered (PX4 takes OFFBOARD only from a
        running stream; a lockstep simulator paces itself by the answers): level at the
        current heading, at ``tick.idle_thrust`` (or nothing)."""
        s = v.session
        a = s.telemetry.attitude
        assert a is not None
        airborne = s.telemetry.landed_state == mav.MAV_LANDED_STATE_IN_AIR and s.armed
        hover = v.profile.hover_throttle if v.profile is not None else None
        thrust = idle_thrust(s.armed, connecting, taking_off and s.autopilot != PX4, airborne, hover)
        if thrust is None:
            return
        s.link.send(
            codec.attitude_target(s.sysid, stamp_ms, np.array([0.0, 0.0, a.euler_enu_flu[2]]), thrust)
        )
        v.stream_first_ms, v.stream_last_ms = stream_window(stamp_ms, v.stream_first_ms, v.stream_last_ms)

    # ------------------------------------------------------------------ the mission
    def control_tick(self, v: FlightVehicle, stamp_ms: int) -> None:
        """The leader steps now; a follower joins the pass's batch (``step_followers``)."""
        assert v.kin is not None and v.loop is not None
        s = self.s
        lag = v.session.lag_s
        if lag is not None:
            v.lags.append(lag)
        horizon = tick_horizon(lag, s.flight.prediction)
        t_act = v.kin.t + horizon
        state = v.kin.predicted(t_act, v.schedule)
        ref = self.ref(t_act)
        if v.role == "leader":
            pos_d = ref.pos[0] + ref_shift(s)
            cmd = v.loop.leader_step(t_act, state, pos_d, ref.vel[0], float(ref.yaw[0]))
            self._finish_tick(v, stamp_ms, t_act, horizon, cmd)
            return
        leader = self.leader_at(t_act)
        if leader is None:
            return
        leader = replace(leader, yaw=self.plan.frame_yaw_rad, yaw_rate=0.0)  # the slots' frame
        d, dd = self.offsets(t_act)
        slot = v.slot
        state = joining(state, self.plan.follower_join(slot), t_act)
        tick = FollowerTick(v.loop, t_act, state, leader, d[0, slot], dd[0, slot], float(ref.yaw[0]))
        self._follower_batch.append((v, stamp_ms, horizon, tick))

    def step_followers(self) -> None:
        if not self._follower_batch:
            return
        batch, self._follower_batch = self._follower_batch, []
        for (v, stamp_ms, horizon, tick), cmd in zip(
            batch, followers_step([b[3] for b in batch]), strict=True
        ):
            self._finish_tick(v, stamp_ms, tick.t, horizon, cmd)

    def _finish_tick(self, v: FlightVehicle, stamp_ms: int, t_act: float, horizon: float, cmd: Any) -> None:
        assert v.profile is not None
        if self.watch.fenced(v):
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
        self.watch.apply(refused_setpoint(v.index, problem))

    # ------------------------------------------------------------------ what a tick aims at
    def ref(self, t: float) -> Any:
        """The reference at mission time t, cached: a fleet's ticks share their stamps."""
        hit = self._ref_cache.get(t)
        if hit is None:
            if len(self._ref_cache) > CACHE_SIZE:
                self._ref_cache.clear()
            hit = self._ref_cache[t] = self.plan.reference(np.array([t]))
        return hit

    def offsets(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        hit = self._offset_cache.get(t)
        if hit is None:
            if len(self._offset_cache) > CACHE_SIZE:
                self._offset_cache.clear()
            hit = self._offset_cache[t] = self.s.formation.offsets(np.array([t]))
        return hit

    def leader_at(self, t: float) -> Kinematics | None:
        """The leader predicted to t; the followers of one stamp share it."""
        k = self.leader.kin
        if k is None:
            return None
        key = (k.t, t)
        if self._leader_cache is None or self._leader_cache[0] != key:
            self._leader_cache = (key, k.predicted(t, self.leader.schedule))
        return self._leader_cache[1]

    def desired(self, v: FlightVehicle, k: Kinematics) -> np.ndarray:
        """Where v should be at its telemetry's time: the reference, or its slot around the
        leader's newest state carried to that time."""
        if v.role == "leader":
            return np.asarray(self.ref(k.t).pos[0] + ref_shift(self.s))
        lk = self.leader_at(k.t)
        if lk is None:
            return np.full(3, math.nan)
        off = self.offsets(k.t)[0][0, v.slot]
        join, _ = self.plan.follower_join(v.slot).at(np.array([k.t]))
        return lk.pos + offsets_in_world(off, self.plan.frame_yaw_rad) + join[0]

    # ------------------------------------------------------------------ the record
    def record_pass(self) -> None:
        """Errors and signals are logged after every setpoint of the pass has gone out: the
        logging is not on any vehicle's telemetry-to-setpoint path."""
        for args in self._to_record:
            self._record(*args)
        self._to_record.clear()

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
        desired = self.desired(v, k)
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
            self.io.log_message(codec.signals(v.index, stamp_ms, values))
