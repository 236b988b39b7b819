"""A log's vehicles put back into one world frame and on one clock, as ``quadlink fly`` had
them, and their tracks: the input of the metrics, the figures and the what-if.

A ``quadlink fly`` log says everything itself: the vehicle table, each vehicle's world origin
and clock (``ql_world``, exact to float64) and which telemetry each control tick answered
(``ql_ctl``). For other logs the world comes from HOME_POSITION (or the config's offsets) and
the clock is the log's own; with a config, the mission starts when the leader first follows
setpoints (OFFBOARD / GUIDED).

What it makes (``Member``, ``RebuiltFlight``) is in ``rebuilt``; the mission clock of a log
quadlink did not fly, in ``mission_clock``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.fly.clock import mission_time_s
from quadlink.logs.flightlog import FlightLog, QuadlinkRecords, VehicleLog
from quadlink.model.frames import geodetic_to_enu
from quadlink.model.mission import Heading, Join

from ..errors import QuadlinkError
from ..mavlink.codec import SIGNAL_FIELDS
from ..mavlink.modes import follows_setpoints_name
from .mission_clock import _align, _fleet_clock, _scenario_offset, _stamped
from .rebuilt import Member, RebuiltFlight, accepted

Array = NDArray[np.float64]
_SIG = {name: k for k, name in enumerate(SIGNAL_FIELDS)}


def rebuild(flog: FlightLog, s: Scenario | None) -> RebuiltFlight:
    q = flog.quadlink
    if q is not None and q.world:
        return _ours(flog, q, s)
    return _theirs(flog, s)


# ---------------------------------------------------------------------- quadlink's logs
def _ours(flog: FlightLog, q: QuadlinkRecords, s: Scenario | None) -> RebuiltFlight:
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
    f = RebuiltFlight(flog, members, True, t0_ms)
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


def _check_reference(f: RebuiltFlight, q: QuadlinkRecords, s: Scenario) -> None:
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
        mission = mission_time_s(sent.stamp_ms, m.clock_offset_ms, t0_ms) >= -1e-9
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
    t = mission_time_s(kin.stamp_ms[jp], m.clock_offset_ms, t0_ms)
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


# ---------------------------------------------------------------------- other logs
def _theirs(flog: FlightLog, s: Scenario | None) -> RebuiltFlight:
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
        f = RebuiltFlight(flog, members, False, None, t_first)
        for m in members:
            _all_samples(f, m, -math.inf, math.inf)
        return f
    t0 = _first_following(members[0])
    f = RebuiltFlight(flog, members, True, None, t0 if t0 is not None else t_first)
    if _stamped(members):
        _fleet_clock(f, f.t0_log_s)
    for m in members:
        lo, hi = _following_span(m)
        _all_samples(f, m, lo, hi)
    _align(f, s)
    f.scenario_offset_s = _scenario_offset(f, s)
    return f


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


def _all_samples(f: RebuiltFlight, m: Member, lo: float, hi: float) -> None:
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
