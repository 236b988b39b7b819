"""What-if: the recorded telemetry fed through the controllers again, with other gains, open
loop (the recorded states stay as they were), tick by tick as the flight loop had it.

For a ``quadlink fly`` log the re-run follows the flight loop step for step: the same ticks
(``ql_ctl``) on the same telemetry, the same prediction horizon, the leader's newest state for
the followers, the Smith-predictor schedule and the leader's bias observer, the integrators
reset where the flight reset them. With the gains the flight was flown with it therefore gives
back the logged setpoints to within their float32 rounding. For other logs every position
report while the vehicle followed setpoints is a tick, without prediction, compared with the
setpoint the log shows sent next.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.fly.clock import mission_time_s
from quadlink.fly.control import (
    BiasObserver,
    Command,
    FollowerTick,
    Kinematics,
    OuterLoop,
    followers_step,
    joining,
)
from quadlink.model import frames
from quadlink.report.replay_result import WhatIfVehicle

from ..control.constants import GRAVITY
from ..control.gains import GainSet
from ..control.leader import Limits
from ..mavlink.codec import SIGNAL_FIELDS, ThrustProfile
from .rebuilt import Member, RebuiltFlight, accepted

Array = NDArray[np.float64]
_SIG = {name: k for k, name in enumerate(SIGNAL_FIELDS)}
RESET_MARK = "(integrators reset)"  # how the flight's resume event reads


@dataclass
class _Tick:
    seq: int  # its place in the file (a .tlog), or -1
    key: float  # what orders the ticks: seq in a .tlog (the loop's own order), else the time
    member: int  # index into the flight's members
    row: int  # the track sample
    horizon_s: float


@dataclass
class _State:
    m: Member
    loop: OuterLoop
    profile: ThrustProfile
    schedule: deque[tuple[float, Array]] = field(default_factory=lambda: deque(maxlen=32))
    bias: BiasObserver = field(default_factory=BiasObserver)
    last: Command | None = None
    kin: Kinematics | None = None
    kin_row: int = -1  # the position report kin was built from
    pos_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # reports taken
    att_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pos_seq: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # their seqs
    att_seq: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    out: list[tuple[int, Array, float]] = field(default_factory=list)  # (row, eta_d, thrust)


def what_if(
    f: RebuiltFlight,
    s: Scenario,
    gains: GainSet,
    default_hover: float = 0.5,
    progress: Callable[[float, float], None] | None = None,
) -> list[WhatIfVehicle]:
    """Re-compute every tick's setpoint with ``gains``; returns flown vs new, per vehicle.
    progress(done, total) [ticks] is called about once a second on long logs."""
    states = [_state(m, s, gains, default_hover) for m in f.members]
    if s.flight.start == "takeoff":  # the flight started its laws in the air, as fly does
        for st in states:
            st.loop.reset(airborne=True)
    ticks = _ticks(f)
    resets = _resets(f)
    shift = np.array([0.0, 0.0, s.flight.takeoff_altitude_m]) if s.flight.start == "takeoff" else np.zeros(3)
    k = 0
    shown = time.monotonic()
    while k < len(ticks):
        end = k + 1
        while end < len(ticks) and _same_pass(f, ticks[end - 1], ticks[end]):
            end += 1
        for seq, member in list(resets):
            if seq < ticks[k].seq:
                _reset(states[member])
                resets.remove((seq, member))
        _pass(f, s, states, ticks[k:end], shift)
        k = end
        if progress is not None and time.monotonic() - shown > 1.0:
            shown = time.monotonic()
            progress(k, len(ticks))
    return [_result(f, st) for st in states]


def _state(m: Member, s: Scenario, gains: GainSet, default_hover: float) -> _State:
    configured = next((c.hover_throttle for c in s.vehicles if c.name == m.name), None)
    hover = m.hover_throttle or configured or default_hover  # logged, configured, or a guess
    weight = m.weight_n if m.weight_n is not None else s.airframe.mass_kg * GRAVITY
    profile = ThrustProfile(hover, weight)
    limits = Limits(
        s.limits.max_tilt_rad,
        s.limits.thrust_min_weight * weight,
        min(s.limits.thrust_max_weight * weight, profile.max_thrust_n),
    )
    loop = OuterLoop(m.role, gains, limits, weight)
    loop.warm_up()
    st = _State(m, loop, profile)
    st.pos_rows = m.pos_rows
    st.att_rows = accepted(m.log.attitude.stamp_ms, strict=False)
    if m.log.kinematic.seq.size:
        st.pos_seq = m.log.kinematic.seq[st.pos_rows]
    if m.log.attitude.seq.size:
        st.att_seq = m.log.attitude.seq[st.att_rows]
    return st


def _reset(st: _State) -> None:
    st.loop.reset(airborne=True)  # a resume, in the air
    st.schedule.clear()
    st.bias.reset()


def _ticks(f: RebuiltFlight) -> list[_Tick]:
    q = f.log.quadlink
    out = []
    for i, m in enumerate(f.members):
        sig = q.signals.get(m.index) if q is not None else None
        for row, sig_row in enumerate(m.tick_rows):
            if sig is not None and f.t0_ms is not None:
                seq = int(sig.seq[sig_row])
                horizon = float(sig.values[sig_row, _SIG["horizon_s"]])
                if sig.values.shape[1] > _SIG["horizon_lo_s"]:  # logs since the field was added
                    horizon += float(sig.values[sig_row, _SIG["horizon_lo_s"]])
            else:
                seq = int(m.log.kinematic.seq[m.kin_rows[row]]) if _file_ordered(f) else -1
                horizon = 0.0
            key = float(seq) if _file_ordered(f) else m.track.t[row]
            out.append(_Tick(seq, key, i, row, horizon if math.isfinite(horizon) else 0.0))
    out.sort(key=lambda t: (t.key, t.member))
    return out


def _file_ordered(f: RebuiltFlight) -> bool:
    """One .tlog: its records are in the order the flight loop saw things. ULogs and
    dataflash logs (and several files) are ordered by time instead."""
    return f.log.format == "tlog" and len(f.log.paths) == 1


def _same_pass(f: RebuiltFlight, a: _Tick, b: _Tick) -> bool:
    """One pass of the flight loop: its records are written back to back (a .tlog), or the
    ticks share a time (other logs)."""
    return b.seq == a.seq + 1 if _file_ordered(f) else abs(b.key - a.key) < 1e-9


def _resets(f: RebuiltFlight) -> list[tuple[int, int]]:
    q = f.log.quadlink
    if q is None:
        return []
    index = {m.name: i for i, m in enumerate(f.members)}
    return [(seq, index[name]) for _t, name, what, seq in q.events if RESET_MARK in what and name in index]


def _kinematics(st: _State, row: int) -> Kinematics:
    """The tick's state as the flight loop built it from the telemetry."""
    m, tr = st.m, st.m.track
    # The yaw rate of the attitude report the tick used: the flight's own scalar path.
    yaw_rate = 0.0  # a log without attitude reports none
    if m.log.attitude.t_s.size:
        roll, pitch, _yaw = (float(x) for x in _euler_at(m, row))
        rates = frames.flu_to_frd(_rates_at(m, row))
        yaw_rate = float(frames.body_rates_frd_to_euler_rates_enu_flu(roll, pitch, rates)[2])
    accel = st.last.accel if st.last is not None else np.zeros(3)
    return Kinematics(tr.t[row], tr.pos[row].copy(), tr.vel[row].copy(), tr.yaw[row], yaw_rate, accel)


def _pass(f: RebuiltFlight, s: Scenario, states: list[_State], ticks: list[_Tick], shift: Array) -> None:
    batch: list[tuple[_State, int, FollowerTick]] = []
    for tk in ticks:
        st = states[tk.member]
        kin = _kinematics(st, tk.row)
        if st.m.role == "leader":
            bias = st.bias.update(kin.t, kin.vel, st.schedule)
            kin.accel_bias = bias.copy()
        st.kin, st.kin_row = kin, int(st.m.kin_rows[tk.row])
        t_act = kin.t + tk.horizon_s
        state = kin.predicted(t_act, st.schedule)
        ref = f.reference(s)(np.array([t_act]))
        if st.m.role == "leader":
            cmd = st.loop.leader_step(t_act, state, ref.pos[0] + shift, ref.vel[0], float(ref.yaw[0]))
            _finish(st, tk.row, t_act, cmd)
            continue
        lead = next((x for x in states if x.m.role == "leader"), None)
        lead_kin = _leader_kin(f, lead, tk.seq) if lead is not None else None
        if lead is None or lead_kin is None:
            continue  # no leader in the log (its record lost): nothing to follow
        leader = lead_kin.predicted(t_act, lead.schedule)
        if f.frame_yaw is not None:  # the slots' frame the flight used
            leader = replace(leader, yaw=f.frame_yaw, yaw_rate=0.0)
        d, dd = s.formation.offsets(np.array([t_act]))
        slot = st.m.index - 1
        state = joining(state, st.m.join, t_act)
        batch.append(
            (
                st,
                tk.row,
                FollowerTick(st.loop, t_act, state, leader, d[0, slot], dd[0, slot], float(ref.yaw[0])),
            )
        )
    if batch:
        for (st, row, tick), cmd in zip(batch, followers_step([b[2] for b in batch]), strict=True):
            _finish(st, row, tick.t, cmd)


def _leader_kin(f: RebuiltFlight, lead: _State, seq: int) -> Kinematics | None:
    """The leader's state a follower's tick used: the flight loop's newest, built from the
    leader's newest report before the tick (a report it did not tick on, too: before the
    mission's first leader tick, or while the leader was not flying)."""
    m = lead.m
    if m.role != "leader" or f.log.quadlink is None or not f.log.quadlink.world or f.t0_ms is None:
        return lead.kin  # other logs: the leader's newest tick in time
    kin, att = m.log.kinematic, m.log.attitude
    rows = lead.pos_rows
    j = int(np.searchsorted(lead.pos_seq, seq)) - 1
    if j < 0:
        return None
    row = int(rows[j])
    if lead.kin is not None and row == lead.kin_row:
        return lead.kin
    arows = lead.att_rows
    ja = int(np.searchsorted(lead.att_seq, _processed_at(m, row, seq))) - 1
    if ja < 0:
        return None
    roll, pitch, yaw = (float(x) for x in att.euler_enu_flu[arows[ja]])
    rates = frames.flu_to_frd(att.rates_flu[arows[ja]])
    yaw_rate = float(frames.body_rates_frd_to_euler_rates_enu_flu(roll, pitch, rates)[2])
    t = float(mission_time_s(float(kin.stamp_ms[row]), m.clock_offset_ms, f.t0_ms))
    pos = m.origin_enu + kin.pos_local_enu[row]
    return Kinematics(t, pos, kin.vel_enu[row].copy(), yaw, yaw_rate, np.zeros(3))


def _processed_at(m: Member, row: int, before: int) -> int:
    """When the flight loop took position report ``row``: the idle setpoint it answered it
    with (sent before the mission, echoing its stamp), so that its attitude is the one the
    loop had then, not a newer one; without such an answer, ``before``."""
    kin, sent = m.log.kinematic, m.log.sent
    after = np.nonzero(
        (sent.seq > kin.seq[row]) & (sent.seq < before) & (sent.stamp_ms == kin.stamp_ms[row])
    )[0]
    return int(sent.seq[after[0]]) if after.size else before


def _finish(st: _State, row: int, t_act: float, cmd: Command) -> None:
    st.last = cmd
    st.schedule.append((t_act, cmd.accel))
    st.out.append((row, cmd.eta_d.copy(), st.profile.normalized(cmd.thrust_n)))


def _euler_at(m: Member, row: int) -> Array:
    return m.log.attitude.euler_enu_flu[m.att_rows[row]]


def _rates_at(m: Member, row: int) -> Array:
    return m.log.attitude.rates_flu[m.att_rows[row]]


def _result(f: RebuiltFlight, st: _State) -> WhatIfVehicle:
    m = st.m
    rows = np.array([r for r, _e, _u in st.out], dtype=np.int64)
    t = np.array(m.track.t)[rows] if rows.size else np.zeros(0)
    new_e = np.array([e for _r, e, _u in st.out]).reshape(-1, 3)
    new_u = np.array([u for _r, _e, u in st.out])
    flown_e, flown_u = _flown(f, m, rows)
    return WhatIfVehicle(m.name, t, flown_e, flown_u, new_e, new_u)


def _flown(f: RebuiltFlight, m: Member, rows: NDArray[np.int64]) -> tuple[Array, Array]:
    """The setpoints the flight sent at those ticks: quadlink's logged signals, or for other
    logs the first SET_ATTITUDE_TARGET sent after the tick's telemetry (an onboard log holds
    none: the first attitude setpoint it reports following)."""
    q = f.log.quadlink
    sig = q.signals.get(m.index) if q is not None else None
    if sig is not None and f.t0_ms is not None:
        v = sig.values[m.tick_rows[rows]]
        return v[:, _SIG["roll_d_rad"] : _SIG["yaw_d_rad"] + 1].copy(), v[:, _SIG["thrust_norm"]].copy()
    sent = m.log.sent if m.log.sent.t_s.size else m.log.target  # an onboard log: what it followed
    if sent.t_s.size == 0:
        return np.full((rows.size, 3), math.nan), np.full(rows.size, math.nan)
    tick_t = m.tick_log_t[rows]
    j = np.searchsorted(sent.t_s, tick_t)
    ok = j < sent.t_s.size
    j = np.minimum(j, sent.t_s.size - 1)
    near = ok & (sent.t_s[j] - tick_t < 0.1)
    e = np.where(near[:, None], sent.euler_enu_flu[j], math.nan)
    u = np.where(near, sent.thrust[j], math.nan)
    return e, u


def summary(vehicles: list[WhatIfVehicle]) -> dict[str, Any]:
    """Per vehicle: how far the new setpoints are from the flown ones (max and RMS)."""
    out: dict[str, Any] = {}
    for v in vehicles:
        if v.t.size == 0:
            out[v.name] = {"ticks": 0}
            continue
        de = v.euler_new - v.euler_flown
        de[:, 2] = (de[:, 2] + math.pi) % (2 * math.pi) - math.pi
        du = v.thrust_new - v.thrust_flown
        ok = np.all(np.isfinite(de), axis=1) & np.isfinite(du)
        if not np.any(ok):
            out[v.name] = {"ticks": int(v.t.size), "compared": 0}
            continue
        out[v.name] = {
            "ticks": int(v.t.size),
            "compared": int(np.count_nonzero(ok)),
            "max_abs_rad": [float(x) for x in np.max(np.abs(de[ok]), axis=0)],
            "rms_rad": [float(x) for x in np.sqrt(np.mean(de[ok] ** 2, axis=0))],
            "thrust_max_abs": float(np.max(np.abs(du[ok]))),
            "thrust_rms": float(np.sqrt(np.mean(du[ok] ** 2))),
        }
    return out


def summary_rows(doc: dict[str, Any]) -> list[list[str]]:
    rows = [
        [
            "vehicle",
            "ticks",
            "max |d roll| [deg]",
            "max |d pitch| [deg]",
            "max |d yaw| [deg]",
            "max |d thrust|",
        ]
    ]
    for name, v in doc.items():
        if "max_abs_rad" not in v:
            rows.append([name, str(v.get("ticks", 0)), "-", "-", "-", "-"])
            continue
        rows.append(
            [
                name,
                str(v["ticks"]),
                *(f"{math.degrees(x):.4f}" for x in v["max_abs_rad"]),
                f"{v['thrust_max_abs']:.5f}",
            ]
        )
    return rows
