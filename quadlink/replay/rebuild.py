"""A log's vehicles put back into one world frame and on one clock, as ``quadlink fly`` had
them, and their tracks: the input of the metrics, the figures and the what-if.

A ``quadlink fly`` log says everything itself: the vehicle table, each vehicle's world origin
and clock (``ql_world``, exact to float64) and which telemetry each control tick answered
(``ql_ctl``). For other logs the world comes from HOME_POSITION (or the config's offsets) and
the clock is the log's own; with a config, the mission starts when the leader first follows
setpoints (OFFBOARD / GUIDED).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.fly.record import Track
from quadlink.logs.flightlog import FlightLog, Kinematic, QuadlinkRecords, VehicleLog
from quadlink.model.formation import offsets_in_world
from quadlink.model.frames import geodetic_to_enu
from quadlink.model.mission import Heading, Join, MissionReference
from quadlink.model.trajectory import Trajectory

from ..errors import QuadlinkError
from ..mavlink.codec import SIGNAL_FIELDS
from ..mavlink.modes import follows_setpoints_name
from ..mavlink.trust import PositionGate, StampTrack

Array = NDArray[np.float64]
_SIG = {name: k for k, name in enumerate(SIGNAL_FIELDS)}


@dataclass
class Member:
    """One vehicle of the flight: who it is, where its origin is, and its clock."""

    index: int  # 0 the leader, then the followers in formation-slot order; or log order
    name: str
    role: str  # leader | follower | vehicle
    sysid: int
    log: VehicleLog
    origin_enu: Array  # (3,) [m]
    clock_offset_ms: float = 0.0  # its clock minus the leader's (quadlink logs)
    hover_throttle: float | None = None
    weight_n: float | None = None
    tick_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tick_log_t: Array = field(default_factory=lambda: np.zeros(0))  # (k,) log time of each tick's telemetry
    # (k,) each tick's attitude and position report: rows of log.attitude, log.kinematic
    att_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    kin_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    track: Track = field(default_factory=Track)
    join: Join = field(default_factory=Join)  # its path to its place at mission start (quadlink logs)
    _taken: NDArray[np.int64] | None = None

    @property
    def pos_rows(self) -> NDArray[np.int64]:
        """The rows of log.kinematic the flight loop took (``taken_positions``)."""
        if self._taken is None:
            self._taken = taken_positions(self.log.kinematic)
        return self._taken


@dataclass
class Flight:
    log: FlightLog
    members: list[Member]
    mission_clock: bool  # tracks are on mission time (else the log's clock from its start)
    t0_ms: float | None = None  # quadlink logs: mission start on the fleet clock
    t0_log_s: float = 0.0  # the log time of track time 0 (quadlink logs: of the first tick)
    scenario_offset_s: float = 0.0
    alignment_s: float | None = None  # other logs with a config: the fitted shift of mission time 0
    heading: Heading | None = None  # quadlink logs: the mission's heading (None: the reference's yaw)
    frame_yaw: float | None = None  # quadlink logs: the slots' frame (None: the leader's measured yaw)

    def reference(self, s: Scenario) -> Trajectory:
        """What the leader was asked to fly: the config's reference with the flight's heading
        and the leader's join (``quadlink.model.mission``), as ``quadlink fly`` flew it."""
        lead = next((m for m in self.members if m.role == "leader"), None)
        join = lead.join if lead is not None else Join()
        if self.heading is None and join.duration_s <= 0.0:
            return s.reference
        return MissionReference(s.reference, self.heading, join)

    def to_track_time(self, t_log_s: Array, m: Member | None = None) -> Array:
        """Log times [s] on the tracks' clock. A quadlink log is stamped in wall time, and a
        lockstep flight's mission time runs faster than that: its log times go through the
        vehicle's own telemetry (log time -> its stamp) onto the mission clock."""
        t = np.asarray(t_log_s, dtype=np.float64)
        m = m if m is not None else (self.members[0] if self.members else None)
        if self.t0_ms is None or m is None or m.log.kinematic.t_s.size < 2:
            return t - self.t0_log_s
        kin = m.log.kinematic
        rows = m.pos_rows
        lt = np.maximum.accumulate(kin.t_s[rows])
        stamp = np.interp(t, lt, kin.stamp_ms[rows])
        stamp = np.where(t < lt[0], kin.stamp_ms[rows[0]] + (t - lt[0]) * 1e3, stamp)
        stamp = np.where(t > lt[-1], kin.stamp_ms[rows[-1]] + (t - lt[-1]) * 1e3, stamp)
        return np.asarray((stamp - m.clock_offset_ms) * 1e-3 - self.t0_ms * 1e-3)

    def sample_time(self, m: Member, t_log_s: Array, stamp_ms: Array) -> Array:
        """Samples' times on the tracks' clock: from their own stamps where the flight's clock
        is known (a quadlink log), else from the log's clock."""
        if self.t0_ms is not None and stamp_ms.size and np.all(np.isfinite(stamp_ms)):
            return np.asarray((stamp_ms - m.clock_offset_ms) * 1e-3 - self.t0_ms * 1e-3)
        return self.to_track_time(t_log_s, m)


def rebuild(flog: FlightLog, s: Scenario | None) -> Flight:
    q = flog.quadlink
    if q is not None and q.world:
        return _ours(flog, q, s)
    return _theirs(flog, s)


# ---------------------------------------------------------------------- quadlink's logs
def _ours(flog: FlightLog, q: QuadlinkRecords, s: Scenario | None) -> Flight:
    table = sorted(q.table)
    if s is not None:
        _check_table(table, s)
    members = []
    for index, name, role, sysid in table:
        w = q.world.get(index)
        v = flog.vehicles.get(sysid)
        if w is None or v is None:
            # lost before the mission began, or its placement record lost on the way
            what = "no telemetry" if v is None else "no ql_world record (where it was in the world)"
            flog.problems.append(f"{name} (sysid {sysid}): {what}: not measured")
            continue
        m = Member(index, name, role, sysid, v, w.origin_enu, w.clock_offset_ms, w.hover_throttle, w.weight_n)
        m.join = Join(
            (float(w.join_enu_m[0]), float(w.join_enu_m[1]), float(w.join_enu_m[2])),
            w.join_s,
            (float(w.join_rate_enu_m_s[0]), float(w.join_rate_enu_m_s[1]), float(w.join_rate_enu_m_s[2])),
        )
        t0 = w.t0_ms
        _ticks(m, q, t0)
        members.append(m)
    t0_ms = next(iter(q.world.values())).t0_ms
    f = Flight(flog, members, True, t0_ms)
    lead_world = next((q.world.get(i) for i, _n, role, _s in table if role == "leader"), None)
    if lead_world is not None and lead_world.heading is not None:
        start, end, rate = lead_world.heading
        f.heading = Heading(start, None if math.isnan(end) else end, rate)
    if lead_world is not None:
        f.frame_yaw = lead_world.frame_yaw_rad
    if s is not None:
        _check_reference(f, q, s)
    if members and members[0].tick_log_t.size:
        lead = members[0]
        f.t0_log_s = float(lead.tick_log_t[0] - lead.track.t[0])
    if s is not None and s.flight.sim is not None and members:
        lead = members[0]
        t0s = q.scenario_t0_ms.get(lead.sysid)
        if t0s is not None:
            f.scenario_offset_s = round(((t0s - lead.clock_offset_ms) * 1e-3 * 1000.0 - t0_ms) / 1000.0, 3)
    return f


def _check_table(table: list[tuple[int, str, str, int]], s: Scenario) -> None:
    logged = {(name, role) for _i, name, role, _s in table}
    config = {(v.name, v.role) for v in s.vehicles}
    if logged != config:
        show = ", ".join(f"{n} ({r})" for n, r in sorted(logged))
        raise QuadlinkError(
            f"{s.source}: vehicles: expected the log's vehicles ({show}), got "
            + ", ".join(f"{n} ({r})" for n, r in sorted(config))
        )


MISMATCH_M = 0.01  # the log's own reference this far from the config's: another config


def _check_reference(f: Flight, q: QuadlinkRecords, s: Scenario) -> None:
    """The config must be the one flown: the leader's logged aim (``ql_ctl`` des_*, float32)
    must be the config's reference at the same mission times."""
    lead = next((m for m in f.members if m.role == "leader"), None)
    sig = q.signals.get(lead.index) if lead is not None else None
    if lead is None or sig is None or not lead.track.t or sig.values.shape[1] <= _SIG["des_z_m"]:
        return
    des = sig.values[lead.tick_rows, _SIG["des_x_m"] : _SIG["des_z_m"] + 1]
    shift = np.array([0.0, 0.0, s.flight.takeoff_altitude_m]) if s.flight.start == "takeoff" else np.zeros(3)
    gap = np.linalg.norm(f.reference(s)(np.array(lead.track.t)).pos + shift - des, axis=1)
    worst = float(np.nanmax(gap)) if gap.size else 0.0
    if worst > MISMATCH_M:
        raise QuadlinkError(
            f"{s.source}: reference: expected the config this flight was flown with, but the log's "
            f"leader aimed up to {worst:.3f} m away from this config's reference ({f.log.paths[0]})"
        )


def _ticks(m: Member, q: QuadlinkRecords, t0_ms: float) -> None:
    """Each logged tick's reported state, found as the flight loop had it: its position is the
    telemetry of the tick's stamp, its attitude the newest the loop had taken by then. The
    ticks are the ``ql_ctl`` records (``tick_rows`` index them), else the setpoints sent."""
    sig = q.signals.get(m.index)
    kin, att = m.log.kinematic, m.log.attitude
    if kin.t_s.size == 0 or att.t_s.size == 0:
        return
    if sig is not None and sig.t_s.size:
        seq, stamp = sig.seq, sig.stamp_ms
        eta = sig.values[:, _SIG["roll_d_rad"] : _SIG["yaw_d_rad"] + 1]
        flag = sig.values[:, _SIG["flags"]].astype(np.int64)
    else:
        # flown with ``flight.signals: false``: the mission's setpoints echo the ticks' stamps
        sent = m.log.sent
        mission = (sent.stamp_ms - m.clock_offset_ms) * 1e-3 - t0_ms * 1e-3 >= -1e-9
        seq, stamp, eta = sent.seq[mission], sent.stamp_ms[mission], sent.euler_enu_flu[mission]
        flag = np.zeros(seq.size, dtype=np.int64)
        m.track.flags_known = False
    pos_rows = m.pos_rows
    att_rows = accepted(att.stamp_ms, strict=False)
    jp = np.searchsorted(kin.seq[pos_rows], seq) - 1
    ja = np.searchsorted(att.seq[att_rows], seq) - 1
    good = (jp >= 0) & (ja >= 0)
    jp, ja = pos_rows[np.maximum(jp, 0)], att_rows[np.maximum(ja, 0)]
    good &= kin.stamp_ms[jp] == stamp
    rows = np.nonzero(good)[0]
    m.tick_rows = rows
    jp, ja = jp[rows], ja[rows]
    m.tick_log_t = kin.t_s[jp]
    m.att_rows, m.kin_rows = ja, jp
    t = (kin.stamp_ms[jp] - m.clock_offset_ms) * 1e-3 - t0_ms * 1e-3
    pos = m.origin_enu + kin.pos_local_enu[jp]
    euler = att.euler_enu_flu[ja]
    tilt = np.arccos(np.clip(np.cos(euler[:, 0]) * np.cos(euler[:, 1]), -1.0, 1.0))
    att_err = eta[rows] - euler
    att_err[:, 2] = (att_err[:, 2] + math.pi) % (2 * math.pi) - math.pi
    flags = flag[rows]
    tr = m.track
    for k in range(rows.size):
        tr.add(
            float(t[k]),
            pos[k],
            kin.vel_enu[jp[k]],
            float(euler[k, 2]),
            float(tilt[k]),
            int(flags[k]),
            att_err[k],
        )


def taken_positions(kin: Kinematic) -> NDArray[np.int64]:
    """The position reports the flight loop took, judged in the order they came as the
    session judges them (``mavlink.trust``): a new stamp on the stream's clock, then a
    position a quadrotor can have. Without stamps: every report."""
    n = kin.stamp_ms.size
    if n == 0 or not np.all(np.isfinite(kin.stamp_ms)):
        return np.arange(n, dtype=np.int64)
    track, gate = StampTrack(), PositionGate()
    keep = []
    for i in range(n):
        trial = replace(track)
        verdict, u = trial.accept(int(kin.stamp_ms[i]))
        if verdict == "new":  # a refused position leaves the clock as it was (Session._stamp)
            if gate.judge(u * 1e-3, kin.pos_local_enu[i], kin.vel_enu[i])[0] != "refuse":
                track = trial
                keep.append(i)
            continue
        track = trial
        if verdict in ("old", "held"):
            continue
        if verdict == "reboot":
            gate.forget()
        if gate.judge(u * 1e-3, kin.pos_local_enu[i], kin.vel_enu[i])[0] != "refuse":
            keep.append(i)
    return np.asarray(keep, dtype=np.int64)


def accepted(stamp_ms: Array, strict: bool) -> NDArray[np.int64]:
    """The samples the flight loop took: newer stamps only (positions: strictly newer)."""
    if stamp_ms.size == 0:
        return np.zeros(0, dtype=np.int64)
    before = np.maximum.accumulate(np.concatenate([[-np.inf], stamp_ms[:-1]]))
    keep = stamp_ms > before if strict else stamp_ms >= before
    return np.nonzero(keep)[0]


# ---------------------------------------------------------------------- other logs
def _theirs(flog: FlightLog, s: Scenario | None) -> Flight:
    """A log quadlink did not fly: vehicles in system-id order, or as the config names them."""
    vehicles = [v for _sysid, v in sorted(flog.vehicles.items()) if v.kinematic.t_s.size]
    if not vehicles:
        raise QuadlinkError(
            f"{flog.paths[0]}: no vehicle in the log reports its position (LOCAL_POSITION_NED)"
        )
    named = _named(vehicles, s, flog)
    origins = _origins(named, s, flog)
    members = [Member(i, name, role, v.sysid, v, origins[i]) for i, (name, role, v) in enumerate(named)]
    t_first = min(float(m.log.kinematic.t_s[0]) for m in members)
    if s is None:
        f = Flight(flog, members, False, None, t_first)
        for m in members:
            _all_samples(f, m, -math.inf, math.inf)
        return f
    t0 = _first_following(members[0])
    f = Flight(flog, members, True, None, t0 if t0 is not None else t_first)
    if _stamped(members):
        _fleet_clock(f, f.t0_log_s)
    for m in members:
        lo, hi = _following_span(m)
        _all_samples(f, m, lo, hi)
    _align(f, s)
    f.scenario_offset_s = _scenario_offset(f, s)
    return f


def _scenario_offset(f: Flight, s: Scenario) -> float:
    """A sitl_mock fleet says when its disturbances started (STATUSTEXT ``scenario t0 N ms``,
    its clock): on the mission clock, that many seconds after mission time 0."""
    lead = f.members[0]
    if s.flight.sim is None or f.t0_ms is None:
        return 0.0
    for text in lead.log.texts:
        words = text.text.split()
        if len(words) == 4 and words[:2] == ["scenario", "t0"] and words[3] == "ms":
            return round(((float(words[2]) - lead.clock_offset_ms) - f.t0_ms) / 1000.0, 3)
    return 0.0


# How far the mission's start may be from the leader's first OFFBOARD: a vehicle may sit in
# it for seconds of its own time while another's switch is retried (more in a fleet that runs
# faster than real time until the mission paces it).
ALIGN_WINDOW_S = 30.0


def _align(f: Flight, s: Scenario) -> None:
    """Mission time 0 of a log quadlink did not fly, fitted: the shift within
    +-ALIGN_WINDOW_S of the leader's first OFFBOARD/GUIDED (a heartbeat, 1 Hz, and the switch
    may come well before the mission) that best fits the leader's track to the reference and
    the followers' to their slots, least squares, in two passes (50 ms, then 1 ms)."""
    lead = f.members[0].track
    if len(lead.t) < 10:
        return
    cost = _alignment_cost(f, s)
    coarse = np.arange(-ALIGN_WINDOW_S, ALIGN_WINDOW_S + 1e-9, 0.05)
    costs = np.array([cost(d) for d in coarse])
    # a periodic reference fits at every period: of the near-best, the one nearest the switch
    good = np.nonzero(costs <= costs.min() * 1.05 + 1e-9)[0]
    best = float(coarse[good[np.argmin(np.abs(coarse[good]))]])
    fine = np.arange(best - 0.05, best + 0.05 + 1e-9, 0.001)
    delta = float(fine[int(np.argmin([cost(d) for d in fine]))])
    for m in f.members:
        m.track.t = [t - delta for t in m.track.t]
        _drop_before_start(m)
    f.t0_log_s += delta
    if f.t0_ms is not None:
        f.t0_ms += delta * 1000.0
    f.alignment_s = delta


ALIGN_SPAN_S = 60.0  # the last minute (at most the last half) of the tracks places the mission
ALIGN_SAMPLES = 3000  # per vehicle, evenly spread over that minute
FOLLOWER_WEIGHT = 0.01


def _drop_before_start(m: Member) -> None:
    """Only the mission is measured, as ``quadlink fly`` measures it: samples from time 0 on."""
    tr = m.track
    keep = np.nonzero(np.array(tr.t) >= -1e-9)[0]
    if keep.size == len(tr.t):
        return
    for name in ("t", "pos", "vel", "yaw", "tilt", "flags", "att_err"):
        values = getattr(tr, name)
        setattr(tr, name, [values[k] for k in keep])
    m.tick_rows, m.tick_log_t = m.tick_rows[keep], m.tick_log_t[keep]
    m.att_rows, m.kin_rows = m.att_rows[keep], m.kin_rows[keep]


def _alignment_cost(f: Flight, s: Scenario) -> Callable[[float], float]:
    """cost(delta): the median square of the leader's errors plus that of the followers', with
    mission time t - delta [m^2], over the last ALIGN_SPAN_S (at most the last half) of the
    tracks, each thinned to ALIGN_SAMPLES."""
    lead = f.members[0].track
    lt = np.array(lead.t)
    lpos, lvel, lyaw = np.array(lead.pos), np.array(lead.vel), np.array(lead.yaw)
    # the end of the span is the mission (its start may be seconds of idling in OFFBOARD)
    since = max(lt[-1] - ALIGN_SPAN_S, 0.5 * (lt[0] + lt[-1]))
    near = _thin(np.nonzero(lt >= since)[0])
    ts, at, yaws, poss, slots = [], [], [], [], []
    for m in f.members[1:]:
        t = np.array(m.track.t)
        j = np.searchsorted(lt, t, side="right") - 1
        ok = _thin(np.nonzero((j >= 0) & (t >= since))[0])
        if ok.size:
            ts.append(t[ok])
            at.append(lpos[j[ok]] + lvel[j[ok]] * (t[ok] - lt[j[ok]])[:, None])
            yaws.append(lyaw[j[ok]])
            poss.append(np.array(m.track.pos)[ok])
            slots.append(np.full(ok.size, m.index - 1))
    shift = np.array([0.0, 0.0, s.flight.takeoff_altitude_m]) if s.flight.start == "takeoff" else np.zeros(3)
    lt_n, lpos_n = lt[near], lpos[near]
    if ts:
        t_f, at_f, yaw_f, pos_f = (
            np.concatenate(ts),
            np.concatenate(at),
            np.concatenate(yaws),
            np.concatenate(poss),
        )
        slot_f = np.concatenate(slots)

    def cost(delta: float) -> float:
        # medians: the samples before the mission (the fleet idling in OFFBOARD while another
        # vehicle's switch is retried) fit no shift, and must not pull the fit
        total = float(np.median(np.sum((s.reference(lt_n - delta).pos + shift - lpos_n) ** 2, axis=1)))
        if ts:
            off = s.formation.offsets(t_f - delta)[0][np.arange(t_f.size), slot_f]
            rot = offsets_in_world(off, yaw_f)
            # the leader tracks its reference within millimetres: it sets the time where its
            # reference moves; the followers (whose errors are larger) only where it does not
            total += FOLLOWER_WEIGHT * float(np.median(np.sum((at_f + rot - pos_f) ** 2, axis=1)))
        return total

    return cost


def _thin(rows: NDArray[np.int64]) -> NDArray[np.int64]:
    if rows.size <= ALIGN_SAMPLES:
        return rows
    return rows[np.linspace(0, rows.size - 1, ALIGN_SAMPLES).astype(np.int64)]


def _stamped(members: list[Member]) -> bool:
    return all(
        m.log.kinematic.stamp_ms.size and np.all(np.isfinite(m.log.kinematic.stamp_ms)) for m in members
    )


PAIR_WINDOW_S = 0.05  # log time between two vehicles' reports that relate their clocks ...
PAIR_WINDOW_PERIODS = 1.5  # ... or this many of the leader's report intervals, if longer


def _last_logged_before(lead: Kinematic, kin: Kinematic) -> NDArray[np.intp]:
    """For each of kin's reports, the index of lead's logged last before it (-1: none). By log
    time; by place in the file where the leader's log time steps back (a clock set back must
    not pair reports across the step), if both come from one file's record order."""
    monotonic = bool(np.all(np.diff(lead.t_s) >= 0.0))
    if monotonic or lead.seq.size != lead.t_s.size or kin.seq.size != kin.t_s.size:
        return np.searchsorted(lead.t_s, kin.t_s, side="right") - 1
    return np.searchsorted(lead.seq, kin.seq, side="right") - 1


def _fleet_clock(f: Flight, t0_log_s: float) -> None:
    """The mission clock on the vehicles' own stamps: each vehicle's clock against the
    leader's from reports logged together (the median of their differences from the leader's
    first OFFBOARD on, or over the whole log), and mission time 0 the leader's stamp when it
    first followed setpoints. A pair is the leader's report logged last before the other's
    (in the file's order where the log clock steps back: _last_logged_before), if logged close
    to it (PAIR_WINDOW_S): across a link gap the leader's last report is old. Before the
    switch, a fleet that runs faster than real time until it is answered (sitl_mock in
    lockstep) queues seconds of its time in a loaded reader: such pairs differ by seconds."""
    lead = f.members[0].log.kinematic
    steps = np.diff(lead.t_s)
    steps = steps[steps > 0.0]
    window = max(PAIR_WINDOW_S, PAIR_WINDOW_PERIODS * float(np.median(steps)) if steps.size else 0.0)
    for m in f.members[1:]:
        kin = m.log.kinematic
        j = _last_logged_before(lead, kin)
        ok = j >= 0
        ok[ok] = np.abs(kin.t_s[ok] - lead.t_s[j[ok]]) <= window
        following = ok & (kin.t_s >= t0_log_s)
        use = following if np.count_nonzero(following) >= 8 else ok
        if np.any(use):
            m.clock_offset_ms = float(np.median(kin.stamp_ms[use] - lead.stamp_ms[j[use]]))
    f.t0_ms = float(np.interp(t0_log_s, lead.t_s, lead.stamp_ms))


def _named(
    vehicles: list[VehicleLog], s: Scenario | None, flog: FlightLog
) -> list[tuple[str, str, VehicleLog]]:
    """Each config vehicle's log: by its ``sysid``, else the next system id nobody claimed."""
    if s is None:
        return [(f"sysid{v.sysid}", "vehicle", v) for v in vehicles]
    by_sysid = {v.sysid: v for v in vehicles}
    order = [c for c in s.vehicles if c.role == "leader"] + [c for c in s.vehicles if c.role != "leader"]
    claimed = {c.sysid for c in order if c.sysid is not None}
    free = iter([v.sysid for v in vehicles if v.sysid not in claimed])
    out = []
    for c in order:
        sysid = c.sysid if c.sysid is not None else next(free, None)
        v = by_sysid.get(sysid) if sysid is not None else None
        if v is None:
            have = ", ".join(str(x.sysid) for x in vehicles)
            raise QuadlinkError(
                f"{s.source}: vehicles.{c.name}.sysid: expected one of the log's system ids ({have}), "
                f"got {sysid if sysid is not None else 'none left'} ({flog.paths[0]})"
            )
        out.append((c.name, c.role, v))
    return out


def _origins(named: list[tuple[str, str, VehicleLog]], s: Scenario | None, flog: FlightLog) -> list[Array]:
    if s is not None and s.flight.world_frame == "offsets":
        by_name = {c.name: c for c in s.vehicles}
        return [np.array(by_name[n].origin_enu_m or (0.0, 0.0, 0.0), dtype=np.float64) for n, _r, _v in named]
    homes = [v.home for _n, _r, v in named]
    if any(h is None for h in homes):
        if len(named) > 1:
            missing = ", ".join(
                f"sysid {v.sysid}" for (_n, _r, v), h in zip(named, homes, strict=True) if h is None
            )
            flog.problems.append(f"no HOME_POSITION from {missing}: every vehicle drawn from its own origin")
        return [np.zeros(3) for _ in named]
    origin = (s.flight.gps_origin if s is not None else None) or homes[0]
    assert origin is not None
    return [geodetic_to_enu(*h, origin) for h in homes if h is not None]


def _first_following(m: Member) -> float | None:
    for t, mode in m.log.modes:
        if follows_setpoints_name(mode):
            return t
    return None


def _following_span(m: Member) -> tuple[float, float]:
    """From its first OFFBOARD/GUIDED to when it left it for good (the whole log if never)."""
    spans = [(t, mode) for t, mode in m.log.modes]
    start = _first_following(m)
    if start is None:
        return -math.inf, math.inf
    end = math.inf
    for t, mode in spans:
        if t > start and not follows_setpoints_name(mode):
            end = t
            break
    sent = m.log.sent.t_s
    if sent.size and start <= sent[-1] < end:
        end = float(sent[-1]) + 1e-6  # the mode shows on the next heartbeat; the setpoints stop at once
    return start, end


def _all_samples(f: Flight, m: Member, lo: float, hi: float) -> None:
    """Every position report in [lo, hi) of log time, with the attitude newest at it."""
    kin, att = m.log.kinematic, m.log.attitude
    keep = np.nonzero((kin.t_s >= lo) & (kin.t_s < hi))[0]
    if kin.stamp_ms.size and np.all(np.isfinite(kin.stamp_ms)):
        # one report per stamp: a ground station logging two links logs each twice
        keep = np.intersect1d(keep, m.pos_rows)
    if keep.size == 0:
        return
    if att.t_s.size:
        ja = np.clip(np.searchsorted(att.t_s, kin.t_s[keep], side="right") - 1, 0, att.t_s.size - 1)
        euler = att.euler_enu_flu[ja]
    else:  # a log without attitude: the track still is one (tilt and heading unknown)
        ja = np.zeros(keep.size, dtype=np.int64)
        euler = np.full((keep.size, 3), math.nan)
    tilt = np.arccos(np.clip(np.cos(euler[:, 0]) * np.cos(euler[:, 1]), -1.0, 1.0))
    pos = m.origin_enu + kin.pos_local_enu[keep]
    t = f.sample_time(m, kin.t_s[keep], kin.stamp_ms[keep])
    m.tick_rows = keep
    m.track.flags_known = False
    m.tick_log_t = kin.t_s[keep]
    m.att_rows, m.kin_rows = ja, keep
    for k in range(keep.size):
        m.track.add(
            float(t[k]), pos[k], kin.vel_enu[keep[k]], float(euler[k, 2]), float(tilt[k]), 0, np.zeros(3)
        )
