"""What a flight recorded, tick by tick, and its metrics in ``quadlink sim``'s shape.

Errors are computed from what the vehicles reported (not from the predicted states the laws
saw), after the flight and by the same code for ``quadlink fly`` and ``quadlink replay``: the
leader's tracking error xi_d - xi at its telemetry's time, each follower's formation error
against the leader's reported state at the same time (its newest report at or before that
time, carried forward at its reported velocity: zero time in lockstep).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.model.formation import offsets_in_world
from quadlink.model.mission import Join, MissionReference
from quadlink.model.trajectory import Trajectory
from quadlink.report.metrics import vehicle_metrics

from ..control.gains import GainSet
from .vehicle import Event
from .verdict import DISTURBED_S, JOIN_SETTLE_S, failure_line, oscillating_from, phases

if TYPE_CHECKING:
    from quadlink.mavlink.link import Link

    from .plan import MissionPlan
    from .vehicle import FlightVehicle

Array = NDArray[np.float64]


# A leader report older than this is not carried forward to a follower's time: no error sample.
MAX_LEADER_AGE_S = 0.1


@dataclass
class Track:
    """One vehicle's mission ticks: mission time t [s], world ENU position [m] and velocity
    [m/s] and yaw [rad] as reported, tilt [rad], the limit flags and the attitude error [rad]."""

    t: list[float] = field(default_factory=list)
    pos: list[Array] = field(default_factory=list)
    vel: list[Array] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    tilt: list[float] = field(default_factory=list)
    flags: list[int] = field(default_factory=list)
    att_err: list[Array] = field(default_factory=list)
    last_err: Array | None = None  # the newest tick's error against where it aimed (the live view)
    flags_known: bool = True  # False: a log without the controller's signals (no clamp flags)

    def add(
        self, t: float, pos: Array, vel: Array, yaw: float, tilt: float, flags: int, att_err: Array
    ) -> None:
        self.t.append(t)
        self.pos.append(pos)
        self.vel.append(vel)
        self.yaw.append(yaw)
        self.tilt.append(tilt)
        self.flags.append(flags)
        self.att_err.append(att_err)


def leader_errors(
    s: Scenario, track: Track, ref_shift: Array, reference: Trajectory | None = None
) -> tuple[Array, Array]:
    """(t (m,), xi_d(t) - xi (m, 3)) of the leader's ticks; reference: the mission's (its
    join included), else the config's."""
    t = np.array(track.t, dtype=np.float64)
    if t.size == 0:
        return t, np.zeros((0, 3))
    ref = (reference or s.reference)(t)
    return t, ref.pos + ref_shift - np.array(track.pos)


def follower_errors(
    s: Scenario,
    leader: Track,
    track: Track,
    slot: int,
    join: Join | None = None,
    frame_yaw: float | None = None,
) -> tuple[Array, Array, NDArray[np.int64]]:
    """(t (k,), formation error (k, 3), which of the follower's ticks they are (k,)) against
    the leader's newest report at or before each tick, carried to it at its velocity; join:
    the follower's path to its slot (its start error, taken away over the join)."""
    t = np.array(track.t, dtype=np.float64)
    lt = np.array(leader.t, dtype=np.float64)
    j = np.searchsorted(lt, t, side="right") - 1
    keep: NDArray[np.int64] = np.nonzero(j >= 0)[0]
    keep = keep[t[keep] - lt[j[keep]] <= MAX_LEADER_AGE_S]
    if keep.size == 0:
        return t[:0], np.zeros((0, 3)), keep
    t, j = t[keep], j[keep]
    dt = (t - lt[j])[:, None]
    lead_pos = np.array(leader.pos)[j] + np.array(leader.vel)[j] * dt
    yaw = np.array(leader.yaw)[j] if frame_yaw is None else np.full(j.shape, frame_yaw)
    off = s.formation.offsets(t)[0][:, slot]
    rotated = offsets_in_world(off, yaw)
    err: Array = lead_pos + rotated - np.array(track.pos)[keep]
    if join is not None:
        err = err + join.at(t)[0]
    return t, err, keep


def metrics_document(
    s: Scenario,
    names: list[str],
    roles: list[str],
    tracks: list[Track],
    extra: dict[str, Any],
    scenario_offset_s: float = 0.0,
    ref_shift: Array | None = None,
    slots: list[int] | None = None,
    reference: Trajectory | None = None,
    joins: list[Join] | None = None,
    frame_yaw: float | None = None,
) -> dict[str, Any]:
    """tracks: the leader's first, then the followers' in formation-slot order (or each
    vehicle's slot in ``slots``, the leader's unused: a replay may miss a vehicle).
    scenario_offset_s: when the simulator's disturbance clock started, in mission time (its
    events are that much later on the mission clock); ref_shift (3,) [m]: added to the
    leader's reference (a take-off start flies it that much higher); reference and joins
    (by track): the mission plan's (``quadlink.model.mission``), where a flight had one."""
    events = s.disturbances.event_times() if s.flight.sim is not None else []
    events = [e + scenario_offset_s for e in events]
    leads = s.disturbances.event_leads() if s.flight.sim is not None else []
    vehicles: dict[str, Any] = {}
    longest = 0.0
    shift = np.zeros(3) if ref_shift is None else ref_shift
    lead = tracks[roles.index("leader")] if "leader" in roles else Track()
    disturbed = [(e - lead_s, e + DISTURBED_S) for e, lead_s in zip(events, leads, strict=True)]
    lead_join = reference.join.duration_s if isinstance(reference, MissionReference) else 0.0
    join_end = max([lead_join, *(j.duration_s for j in joins or [])]) + JOIN_SETTLE_S
    for i, (name, role, tr) in enumerate(zip(names, roles, tracks, strict=True)):
        if role == "leader":
            t, err = leader_errors(s, tr, shift, reference)
            rows: NDArray[np.int64] = np.arange(t.size)
        else:
            slot = slots[i] if slots is not None else i - 1
            join = joins[i] if joins is not None else None
            t, err, rows = follower_errors(s, lead, tr, slot, join, frame_yaw)
        if t.size < 2:
            vehicles[name] = {"role": role, "samples": int(t.size)}
            continue
        longest = max(longest, float(t[-1]))
        m = vehicle_metrics(
            t,
            err,
            role,
            events,
            steady_window_s=s.metrics.steady_window_s,
            settle_threshold_m=s.metrics.settle_threshold_m,
            tilt=np.array(tr.tilt)[rows],
            att_err=np.array(tr.att_err)[rows] if role == "leader" else None,
            leads=leads,
            flags=np.array(tr.flags, dtype=np.float64)[rows] if tr.flags_known else None,
            dt=float(np.median(np.diff(t))),
        )
        m["samples"] = int(t.size)
        if not tr.flags_known:
            m["limit_active_s"] = None
        flags = np.array(tr.flags, dtype=np.float64) if tr.flags_known else None
        m["mission"] = phases(t, err, np.array(tr.t), np.array(tr.tilt), flags, join_end, disturbed).as_dict()
        vehicles[name] = m
    return {
        "controller": s.controller,
        "disturbance": s.disturbances.preset if s.flight.sim is not None else None,
        "followers": s.followers_model,
        "duration_s": longest,
        "scenario_duration_s": s.duration_s,
        "config": s.source,
        "gains": s.gains_profile,
        "rates_hz": {"outer": s.rates.outer_hz, "attitude": s.rates.attitude_hz, "plant": s.rates.plant_hz},
        "events_s": events,
        "join_s": join_end - JOIN_SETTLE_S,
        **extra,
        "vehicles": vehicles,
    }


# ---------------------------------------------------------------------- quadlink fly's record
@dataclass
class FlightResult:
    metrics: dict[str, Any]
    events: list[Event]
    completed: bool  # the mission ran to its end
    interrupted: bool
    ok: bool  # completed, nobody lost, released, fenced or too close, nothing diverged
    tlog_path: str
    delays_ms: dict[str, float | None] = field(default_factory=dict)


def world_values(v: FlightVehicle, plan: MissionPlan, t0_ms: float) -> list[float]:
    """Where v is in the world and on the mission clock, and its thrust profile, exact to
    float64 (DEBUG_FLOAT_ARRAY carries float32: each value is logged as two), so that a
    replay rebuilds the same errors and a what-if the same setpoints (``codec.world_record``)."""
    assert v.profile is not None
    origin = v.origin_enu if v.origin_enu is not None else np.zeros(3)
    join = plan.vehicle_join(v.index)
    head = plan.reference.heading
    heading = (
        [math.nan, math.nan, math.nan]
        if head is None or v.index != 0
        else [head.start_rad, math.nan if head.end_rad is None else head.end_rad, head.rate_max]
    )
    return [
        *origin,
        v.clock_offset_ms,
        t0_ms,
        v.profile.hover_throttle,
        v.profile.weight_n,
        *join.offset_enu_m,
        join.duration_s,
        *heading,
        *join.rate_enu_m_s,
        plan.frame_yaw_rad,
        1.0,  # frame_given: this log lays its slots out by frame_yaw_rad
    ]


def flight_result(
    s: Scenario,
    vehicles: list[FlightVehicle],
    events: list[Event],
    tracks: list[Track],
    plan: MissionPlan,
    ref_shift: Array,
    tick_latency_s: deque[float],
    offset_at_start: dict[str, float],
    scenario_offset_s: float,
    outcome: tuple[bool, bool, str],
) -> FlightResult:
    """The flight's metrics document (``metrics.json``) and verdict; events gets the
    oscillation events; outcome: (completed, interrupted, the flight log's path)."""
    completed, interrupted, tlog_path = outcome
    names = [v.name for v in vehicles]
    roles = [v.role for v in vehicles]
    delays = {v.name: (float(np.median(v.lags)) * 1000.0 if v.lags else None) for v in vehicles}
    extra = {
        "flown": "mavlink",
        "completed": completed,
        "interrupted": interrupted,
        "events": [
            {"t_s": e.t_mission_s, "vehicle": e.vehicle, "what": e.what, "loop_s": e.loop_s} for e in events
        ],
        "loop_delay_ms": delays,
        "prediction": s.flight.prediction,
        "vehicles_lost": sorted({e.vehicle for e in events if e.what.startswith("lost")}),
        "tick_latency_ms": _percentiles(tick_latency_s),
        # each clock against the leader's [ms]: as the mission began and as it ended (drift)
        "clock_offset_ms": {
            v.name: {"start": offset_at_start.get(v.name), "end": v.clock_offset_ms} for v in vehicles
        },
    }
    offset = scenario_offset_s
    extra["scenario_clock_offset_s"] = offset
    joins = [plan.vehicle_join(v.index) for v in vehicles]
    doc = metrics_document(
        s, names, roles, tracks, extra, offset, ref_shift, None, plan.reference, joins, plan.frame_yaw_rad
    )
    diverged = any(
        max(v.get("max_abs_m", [0.0])) > s.metrics.diverge_error_m for v in doc["vehicles"].values()
    )
    doc["diverged"] = diverged
    for v in vehicles:  # a steady mean hides a limit cycle: the tilt-limit share does not
        what = oscillating_from(doc["vehicles"].get(v.name, {}), s.limits.tilt_limit_share)
        if what is not None:
            events.append(Event(doc["duration_s"], v.name, what))
            doc["events"].append({"t_s": doc["duration_s"], "vehicle": v.name, "what": what})
    doc["identified"] = {
        v.name: {"dead_time_s": v.identified.dead_time_s, "time_constant_s": v.identified.time_constant_s}
        for v in vehicles
        if v.identified is not None
    }
    doc["gains_flown"] = {v.name: _gains_doc(v.loop.gains, v.role) for v in vehicles if v.loop is not None}
    doc["verdict"] = failure_line([(e.vehicle, e.what) for e in events if e.fails])
    doc["refused"] = {v.name: dict(v.session.refused) for v in vehicles if v.session.refused}
    # What each link could not decode (bad CRC, truncated, unknown id): noise on the wire,
    # counted, never a failure by itself.
    doc["links"] = {v.name: _link_doc(v.session.link) for v in vehicles}
    ok = completed and not interrupted and not diverged and not any(e.fails for e in events)
    return FlightResult(doc, events, completed, interrupted, ok, tlog_path, delays)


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
