"""The mission clock of a log quadlink did not fly (``rebuild``'s other logs): each vehicle's
clock against the leader's from reports logged together (``_fleet_clock``), mission time 0
fitted to the config's reference and slots (``_align``), and when a sitl_mock fleet's
disturbances started on that clock (``_scenario_offset``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.logs.flightlog import Kinematic
from quadlink.model.formation import offsets_in_world

from .rebuilt import Member, RebuiltFlight


def _scenario_offset(f: RebuiltFlight, s: Scenario) -> float:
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


def _align(f: RebuiltFlight, s: Scenario) -> None:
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


def _alignment_cost(f: RebuiltFlight, s: Scenario) -> Callable[[float], float]:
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


def _fleet_clock(f: RebuiltFlight, t0_log_s: float) -> None:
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
