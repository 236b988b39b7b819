"""Many varied copies of a scenario's fleet in one engine run, each with its own outcome.

``runner.simulate`` with variations stops the whole batch at the first divergence: right for a
benchmark, wrong for a study, where a copy that diverges is a result and the others must go on
exactly as if they had flown alone. Here a copy that diverges is taken out of the arrays at the
step it diverged and the engine resumes the rest from that very step (``run_steps(resume=True)``
does only what was left of it), so every copy's record is the one it would have had solo: the
copies share no state, and the kernels treat rows independently.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from quadlink.config.embedded import SITL_MOCK_TICK_HZ
from quadlink.config.scenario import Scenario
from quadlink.control.gain_rule import DEFAULT_RESPONSES

from ..plant.disturbances import Loads
from ..plant.dynamics import PlantParams
from . import engine
from .link import MAX_PREDICTION_S, LinkParams, LinkState, link_arrays, loop_delay, no_link
from .response import ResponseParams, ResponseState, no_response, response_arrays
from .runner import SimResult, Variation, _control, _Fleet, _record, _state, _tables, step_grid

Array = NDArray[np.float64]
DELAY_QUANTUM_S = 0.01  # fly.gains.DELAY_QUANTUM_S: TIMESYNC's delay rounded up to this
Progress = Callable[[float, float], None]


@dataclass
class _Arrays:
    """Everything the engine takes that has a row per vehicle, for the copies still flying."""

    ctl: engine.Control
    state: engine.State
    rec: engine.Record
    plant: PlantParams
    loads_quad: Loads
    loads_point: Loads
    copy_of: NDArray[np.int64]  # (n,) the copy of each row
    row_of: NDArray[np.int64]  # (n,) each row's index in the full batch
    lp: LinkParams
    ls: LinkState
    rp: ResponseParams
    rs: ResponseState


T = TypeVar("T", bound=np.generic)


@dataclass(frozen=True)
class LinkModel:
    """The link of ``quadlink.sim.link``, as sitl_mock's faults say it (``loss=,delay=,jitter=``,
    ``up.delay=``, ``down.delay=``): delays [s] vehicle -> flight side (up) and back (down),
    jitter [s] uniform +- around each, loss per packet each way. lockstep: the link of an
    embedded sitl_mock fleet in lockstep (its tick and boundaries lengthen delayed loops)."""

    up_s: float = 0.0
    down_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    lockstep: bool = False


def _link(
    s: Scenario, fleet: _Fleet, variations: Sequence[Variation], model: LinkModel | None
) -> tuple[LinkParams, LinkState]:
    if model is None:
        return no_link(fleet.n)
    h = 1.0 / s.rates.plant_hz
    period = 1.0 / s.rates.outer_hz
    tick, answer = (1.0 / SITL_MOCK_TICK_HZ, period) if model.lockstep else (0.0, 0.0)
    loop = loop_delay(0.0, model.up_s, model.down_s, tick, answer)  # what TIMESYNC measures
    horizon = loop if s.flight.prediction else 0.0
    nL1, nF1 = len(s.leaders), len(s.followers)
    within = [i for _ in variations for i in range(nL1)] + [nL1 + j for _ in variations for j in range(nF1)]
    seed = np.array(
        [variations[c].link_seed * 64 + w for c, w in zip(fleet.copy_of, within, strict=True)], dtype=np.int64
    )
    p = LinkParams(True, model.up_s, model.down_s, model.jitter_s, model.loss, horizon, seed, tick, answer)
    # the longest loop at any tick: in lockstep the boundaries and the tick grid add at most
    # one answer period and two ticks to the legs (the loop at t = 0 can be shorter)
    longest = model.up_s + model.down_s + 2.0 * model.jitter_s + 2.0 * tick + answer
    max_steps = int(np.ceil(longest / h)) + 1
    # the setpoints sent that a prediction or the bias observer may still need: over the
    # horizon and the longest span a run of lost samples makes (MAX_PREDICTION_S)
    ahead = int(np.ceil((horizon + MAX_PREDICTION_S + 0.125) / period)) + 2
    return link_arrays(p, fleet.n, max_steps, ahead)


def _response(
    s: Scenario, fleet: _Fleet, variations: Sequence[Variation]
) -> tuple[ResponseParams, ResponseState]:
    """The quadrotors' attitude loop as an autopilot's response model when a variation gives one;
    what a variation leaves out is the config's ``attitude.model`` or its autopilot's default."""
    if not any(v.has_response() for v in variations):
        return no_response(fleet.n_quads)
    autopilot = s.flight.sim.personality if s.flight.sim is not None else "px4"
    base = DEFAULT_RESPONSES[autopilot]
    att = s.attitude.model or base.attitude
    thr = s.attitude.thrust_model or base.thrust

    def per_row(name: str, default: float) -> Array:
        values = [getattr(v, name) for v in variations]
        own = np.array([default if x is None else x for x in values])
        return own[np.asarray(fleet.copy_of)[: fleet.n_quads]]

    return response_arrays(
        per_row("dead_time_s", att.dead_time_s),
        per_row("time_constant_s", att.time_constant_s),
        per_row("thrust_dead_time_s", thr.dead_time_s),
        per_row("thrust_time_constant_s", thr.time_constant_s),
        1.0 / s.rates.plant_hz,
    )


def _rule_delay(s: Scenario, lp: LinkParams) -> float:
    """The link delay ``gains: auto`` derives for, as fly's ``gains.loop_delay_s`` takes it: the
    config's, else the loop delay TIMESYNC measures rounded up to 10 ms (none without a link)."""
    if not lp.on:
        return 0.0
    if s.attitude.loop_delay_s is not None:
        return s.attitude.loop_delay_s
    loop = loop_delay(0.0, lp.up_s, lp.down_s, lp.tick_s, lp.answer_s)
    return DELAY_QUANTUM_S * math.ceil(loop / DELAY_QUANTUM_S - 1e-9)


def _take(a: NDArray[T], keep: NDArray[np.bool_], axis: int = 0) -> NDArray[T]:
    return np.ascontiguousarray(np.compress(keep, a, axis=axis))


def _without(arr: _Arrays, gone: set[int]) -> _Arrays:
    """The arrays without the rows of the copies in ``gone``."""
    c = arr.ctl
    keep = np.array([k not in gone for k in arr.copy_of])
    nL, nq = c.n_leaders, c.n_quads
    lead, fol, quad, point = keep[:nL], keep[nL:], keep[:nq], keep[nq:]
    new_index = np.cumsum(keep) - 1  # a kept row's index after the cut
    ctl = c._replace(
        n_leaders=int(lead.sum()),
        n_quads=int(quad.sum()),
        thrust_min=_take(c.thrust_min, keep),
        thrust_max=_take(c.thrust_max, keep),
        hover_thrust=_take(c.hover_thrust, keep),
        leader_of=np.ascontiguousarray(new_index[_take(c.leader_of, fol)]),
        ref_of=_take(c.ref_of, lead),
        offset_of=_take(c.offset_of, fol),
    )
    s = arr.state
    by_leader = {"pos_int", "pos_e20", "pos_res"}
    by_follower = {"p_hat", "form_res", "a_cmd"}
    state = engine.State(
        *(
            _take(v, lead if f in by_leader else fol if f in by_follower else keep)
            for f, v in zip(s._fields, s, strict=True)
        )
    )
    r = arr.rec
    rec = engine.Record(r.t, *(_take(v, keep, axis=1) for v in r[1:]))
    loads_quad = _loads_rows(arr.loads_quad, quad)
    loads_point = _loads_rows(arr.loads_point, point)
    plant = PlantParams(*(_take(v, quad) for v in arr.plant))
    lp = arr.lp._replace(seed=_take(arr.lp.seed, keep))
    ls = LinkState(*(_take(v, keep) for v in arr.ls))  # type: ignore[arg-type]
    rp = ResponseParams(arr.rp.on, *(_take(v, quad) for v in arr.rp[1:]))  # type: ignore[arg-type]
    rs = ResponseState(*(_take(v, quad) for v in arr.rs))
    return _Arrays(
        ctl, state, rec, plant, loads_quad, loads_point, arr.copy_of[keep], arr.row_of[keep], lp, ls, rp, rs
    )


def _loads_rows(d: Loads, keep: NDArray[np.bool_]) -> Loads:
    return d._replace(
        step_amp=_take(d.step_amp, keep),
        torque_amp=_take(d.torque_amp, keep),
        pulse_amp=_take(d.pulse_amp, keep),
        wind=_take(d.wind, keep),
    )


def _diverged_at(arr: _Arrays, m: int, limit: float) -> dict[int, tuple[int, int]]:
    """Copies whose record m shows a divergence: {copy: (status, row)}, by the engine's rule."""
    out: dict[int, tuple[int, int]] = {}
    x, err = arr.rec.x[m], arr.rec.err[m]
    for row in range(x.shape[0]):
        c = int(arr.copy_of[row])
        if c in out:
            continue
        if not np.all(np.isfinite(x[row])):
            out[c] = (engine.NOT_FINITE, row)
        elif float(err[row] @ err[row]) > limit * limit:
            out[c] = (engine.ERROR_TOO_LARGE, row)
    return out


def _copy_result(s: Scenario, fleet: _Fleet, arr: _Arrays, copy: int, m: int, wall: float) -> SimResult:
    """Copy ``copy``'s rows of the first m records, its vehicles named as in the scenario."""
    rows = np.nonzero(arr.copy_of == copy)[0]
    full_rows = arr.row_of[rows]
    r = arr.rec

    def cut(a: Array) -> Array:
        return a[:m, rows].copy()

    names = [fleet.names[i].rsplit("#", 1)[0] for i in full_rows]
    n_quads = int(np.count_nonzero(full_rows < fleet.n_quads))
    return SimResult(
        scenario=s,
        names=names,
        roles=[fleet.roles[i] for i in full_rows],
        t=r.t[:m].copy(),
        x=cut(r.x),
        err=cut(r.err),
        att_err=cut(r.att_err),
        eta_d=cut(r.eta_d),
        u=cut(r.u),
        tau=cut(r.tau),
        v=cut(r.v),
        flags=cut(r.flags),
        wall_s=wall,
        extras={"n_quads": n_quads},
    )


def _diverged(
    s: Scenario, fleet: _Fleet, arr: _Arrays, copy: int, m: int, how: tuple[int, int, float]
) -> SimResult:
    """A diverged copy's result: its first m records, and what diverged when (status, row, t)."""
    why, row, t = how
    r = _copy_result(s, fleet, arr, copy, m, 0.0)
    name = fleet.names[int(arr.row_of[row])].rsplit("#", 1)[0]
    limit = s.metrics.diverge_error_m
    what = "a non-finite state" if why == engine.NOT_FINITE else f"an error above {limit:g} m"
    r.diverged, r.diverged_at_s = True, t
    r.diverged_reason = f"{name} diverged at t = {t:.3f} s: {what}"
    return r


def simulate_batch(
    s: Scenario,
    variations: Sequence[Variation],
    *,
    record_hz: float | None = None,
    progress: Progress | None = None,
    chunk_s: float = 1.0,
    link: LinkModel | None = None,
) -> list[SimResult]:
    """Fly ``len(variations)`` varied copies of the scenario side by side; one result per copy,
    in order, each as if the copy had flown alone (a diverged copy's record ends where it
    diverged, with ``diverged`` and its reason set). ``wall_s`` is the batch's wall time."""
    fleet = _Fleet(s, list(variations))
    h, outer_every, inner_every, rec_every, n_steps, n_rec = step_grid(s, record_hz)
    lp, ls = _link(s, fleet, variations, link)
    rp, rs = _response(s, fleet, variations)
    tables_now = _tables(s, n_steps // outer_every + 2, h * outer_every)
    tables = (
        _tables(s, n_steps // outer_every + 2, h * outer_every, lp.horizon_s) if lp.horizon_s else tables_now
    )
    arr = _Arrays(
        _control(s, fleet, _rule_delay(s, lp)),
        _state(fleet),
        _record(n_rec, fleet.n),
        fleet.plant,
        fleet.loads_quad,
        fleet.loads_point,
        np.asarray(fleet.copy_of, dtype=np.int64),
        np.arange(fleet.n, dtype=np.int64),
        lp,
        ls,
        rp,
        rs,
    )
    done: dict[int, SimResult] = {}
    n_total = n_steps + 1  # one step past the end, so the final state is recorded too
    chunk = max(rec_every, round(chunk_s / h) // rec_every * rec_every)
    wall0 = time.perf_counter()
    k, resume = 0, False
    while k < n_total and arr.copy_of.size:
        k_end = min(n_total, k + chunk)
        status, k_stop, _ = engine.run_steps(
            k, k_end, h, outer_every, inner_every, rec_every, arr.ctl, tables, arr.plant,
            arr.loads_quad, arr.loads_point, arr.state, arr.rec, resume, arr.lp, arr.ls, tables_now,
            arr.rp, arr.rs,
        )  # fmt: skip
        if status == engine.OK:
            k, resume = k_end, False
            if progress is not None:
                progress(min(k * h, s.duration_s), s.duration_s)
            continue
        m = k_stop // rec_every
        stopped = _diverged_at(arr, m, s.metrics.diverge_error_m)
        if not stopped:  # the engine's rule and _diverged_at's are one: cannot happen
            raise RuntimeError(f"the engine stopped at step {k_stop} and no copy diverged")
        for c, (why, row) in stopped.items():
            done[c] = _diverged(s, fleet, arr, c, m + 1, (why, row, k_stop * h))
        arr = _without(arr, set(stopped))
        k, resume = k_stop, True
    wall = time.perf_counter() - wall0
    for c in sorted(set(int(x) for x in arr.copy_of)):
        done[c] = _copy_result(s, fleet, arr, c, n_rec, wall)
    for r in done.values():
        r.wall_s = wall
    return [done[c] for c in range(len(variations))]
