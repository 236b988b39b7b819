"""Build the engine's arrays from a scenario, run it with progress, return what it recorded.

This module, with ``quadlink.cli``, is a composition root: it is where quadlink's
controllers meet sitl_mock's plant (DESIGN.md s2). Nothing on the flight path imports it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.control.attitude import sampled_gain_ratio
from quadlink.control.gain_rule import derive
from quadlink.control.gains import GainSet
from quadlink.report.progress import ProgressLine

from ..plant.disturbances import Loads
from ..plant.dynamics import GRAVITY, Airframe, PlantParams, plant_params
from . import engine
from .link import no_link
from .response import no_response

Array = NDArray[np.float64]

Progress = Callable[[float, float], None]


@dataclass
class Variation:
    """Per-scenario randomization for batch runs (one entry per copy of the fleet), on top of
    what the scenario says. mass_scale is an unknown payload (the controllers keep the
    configured mass unless ``disturbances.recalibrated``); inertia_scale None: inertia scales
    with the mass. The amplitudes, when given, replace the scenario's (N, N m, m/s^2)."""

    mass_scale: float = 1.0
    wind_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    disturbance_scale: float = 1.0
    inertia_scale: float | None = None
    step_n: float | None = None
    torque_nm: float | None = None
    pulse_m_s2: float | None = None
    link_seed: int = 0  # the copy's link draws (``quadlink.sim.link``)
    # an autopilot's attitude loop as its response (``quadlink.sim.response``) [s]; None: the
    # paper's attitude RISE flies the vehicle (any one given: the others from attitude.model)
    dead_time_s: float | None = None
    time_constant_s: float | None = None
    thrust_dead_time_s: float | None = None
    thrust_time_constant_s: float | None = None

    def has_response(self) -> bool:
        return any(
            v is not None
            for v in (
                self.dead_time_s,
                self.time_constant_s,
                self.thrust_dead_time_s,
                self.thrust_time_constant_s,
            )
        )


@dataclass
class SimResult:
    """What a run recorded. Rows of every array are vehicles in ``names`` order."""

    scenario: Scenario
    names: list[str]
    roles: list[str]
    t: Array  # (m,)
    x: Array  # (m, n, 12)
    err: Array  # (m, n, 3)
    att_err: Array  # (m, n, 3)
    eta_d: Array
    u: Array
    tau: Array
    v: Array
    flags: Array
    diverged: bool = False
    diverged_reason: str = ""
    interrupted: bool = False  # stopped by Ctrl-C: the arrays hold what was simulated
    diverged_at_s: float | None = None
    wall_s: float = 0.0
    compile_s: float = 0.0
    extras: dict[str, object] = field(default_factory=dict)


def airframe_of(s: Scenario) -> Airframe:
    """The plant's airframe for a scenario."""
    a = s.airframe
    return Airframe(
        a.mass_kg,
        a.inertia_kg_m2,
        a.drag_linear_n_s_m,
        a.drag_angular_n_m_s,
        a.arm_m,
        a.torque_coeff,
        a.thrust_coeff,
        a.rotor_speed_max_rad_s,
        a.rotors_reversible,
        a.airmode,
    )


def _amplitudes(s: Scenario, v: Variation) -> tuple[Array, Array, Array]:
    """A copy's (step N, torque N m, pulse m/s^2) amplitude vectors on the axes they act on."""
    d = s.disturbances
    step = v.step_n if v.step_n is not None else (d.step_amplitude_n if d.step_enabled else 0.0)
    torque = v.torque_nm if v.torque_nm is not None else (d.torque_amplitude_nm if d.torque_enabled else 0.0)
    pulse = v.pulse_m_s2 if v.pulse_m_s2 is not None else (d.pulse_amplitude_m_s2 if d.pulse_enabled else 0.0)
    k = v.disturbance_scale
    return (
        k * step * np.asarray(d.step_axes),
        k * torque * np.asarray(d.torque_axes),
        k * pulse * np.asarray(d.pulse_axes),
    )


def _loads(
    s: Scenario, rows: Sequence[str], variations: Sequence[Variation], var_of_row: Array, wind: Array
) -> Loads:
    """Loads for vehicles with the given roles; leaders get d_xi and d_eta, followers d_F."""
    d = s.disturbances
    n = len(rows)
    lead = np.array([r == "leader" for r in rows], dtype=np.float64)[:, None]
    amps = [_amplitudes(s, v) for v in variations]
    step, torque, pulse = (np.array([amps[c][j] for c in var_of_row]).reshape(n, 3) for j in range(3))
    # the pulse times are the scenario's whoever's amplitude is given
    any_pulse = d.pulse_enabled or any(v.pulse_m_s2 is not None for v in variations)
    centers = np.asarray(d.pulse_centers_s, dtype=np.float64) if any_pulse else np.zeros(0)
    return Loads(
        step_time=d.step_time_s,
        step_amp=lead * step,
        torque_phase=d.torque_phase_s,
        torque_amp=lead * torque,
        pulse_centers=centers,
        pulse_width=d.pulse_width_s,
        pulse_amp=(1.0 - lead) * pulse,
        wind=np.ascontiguousarray(wind.reshape(n, 3)),
    )


def _subset(p: PlantParams, rows: slice) -> PlantParams:
    return PlantParams(*(np.ascontiguousarray(a[rows]) for a in p))


def _rows(d: Loads, rows: slice) -> Loads:
    """The loads of a subset of the vehicles."""
    return d._replace(
        step_amp=np.ascontiguousarray(d.step_amp[rows]),
        torque_amp=np.ascontiguousarray(d.torque_amp[rows]),
        pulse_amp=np.ascontiguousarray(d.pulse_amp[rows]),
        wind=np.ascontiguousarray(d.wind[rows]),
    )


class _Fleet:
    """The engine's inputs for ``copies`` independent copies of the scenario's fleet."""

    def __init__(self, s: Scenario, variations: Sequence[Variation]) -> None:
        copies = len(variations)
        leaders, followers = s.leaders, s.followers
        nL1, nF1 = len(leaders), len(followers)
        tag = (lambda c: f"#{c}") if copies > 1 else (lambda c: "")
        self.names = [v.name + tag(c) for c in range(copies) for v in leaders] + [
            v.name + tag(c) for c in range(copies) for v in followers
        ]
        self.roles = ["leader"] * (nL1 * copies) + ["follower"] * (nF1 * copies)
        nL, nF = nL1 * copies, nF1 * copies
        n = nL + nF
        point_mass = s.followers_model == "point-mass"
        self.n_quads = nL if point_mass else n
        var_of_row = np.array(
            [i for i in range(copies) for _ in range(nL1)] + [i for i in range(copies) for _ in range(nF1)]
        )
        d = s.disturbances
        own_mass = np.array([variations[i].mass_scale for i in var_of_row])
        own_inertia = np.array(
            [variations[i].mass_scale if variations[i].inertia_scale is None else variations[i].inertia_scale
             for i in var_of_row]
        )  # fmt: skip
        mass_scale = own_mass * d.mass_scale
        af = airframe_of(s)
        full = plant_params([af] * n, mass_scale, own_inertia * d.inertia_scale)
        self.plant = _subset(full, slice(0, self.n_quads))
        wind = np.array([variations[i].wind_enu_m_s for i in var_of_row]) + np.asarray(d.wind_enu_m_s)
        loads = _loads(s, self.roles, variations, var_of_row, wind)
        self.loads_quad = _rows(loads, slice(0, self.n_quads))
        self.loads_point = _rows(loads, slice(self.n_quads, n))
        # What the controllers are told a vehicle weighs (hover calibration, thrust map and
        # limits): the configured mass, a payload being unknown, unless it was re-calibrated.
        told = mass_scale if d.recalibrated else np.ones(n)
        self.weight = s.airframe.mass_kg * GRAVITY * told
        self.copy_of = var_of_row
        spawn = np.array(
            [v.spawn_enu_m for v in leaders] * copies + [v.spawn_enu_m for v in followers] * copies
        )
        self.x0 = np.zeros((n, 12))
        self.x0[:, 0:3] = spawn
        self.x0[:, 8] = float(s.reference(np.array([0.0])).yaw[0])
        self.leader_of = np.array([c * nL1 for c in range(copies) for _ in range(nF1)], dtype=np.int64)
        self.ref_of = np.zeros(nL, dtype=np.int64)
        self.offset_of = np.array([j for _ in range(copies) for j in range(nF1)], dtype=np.int64)
        self.nL, self.nF, self.n = nL, nF, n


def sim_gains(s: Scenario, loop_delay_s: float = 0.0) -> GainSet:
    """The gains the run flies: ``gains: auto`` derives them (``control.gain_rule``) for the
    config's attitude response at this run's rate and no link delay (the engine has none);
    with attitude.loop: autopilot and no model, PX4's. The engine's vehicles fly the paper's
    attitude RISE whatever attitude.loop says (sitl_mock flies the autopilots' own)."""
    if not s.gains_auto:
        return s.gains
    response = s.attitude.response("px4")
    return derive(s.gains, response, loop_delay_s, 1.0 / s.rates.outer_hz, s.airframe.mass_kg).gains


def _control(s: Scenario, f: _Fleet, loop_delay_s: float = 0.0) -> engine.Control:
    g = sim_gains(s, loop_delay_s)
    lim = s.limits
    return engine.Control(
        n_leaders=f.nL,
        n_quads=f.n_quads,
        controller=engine.RISE if s.controller == "rise" else engine.PD,
        lam=g.position.lam,
        sigma=g.position.sigma,
        ks1=g.position.ks,
        beta1=g.position.beta,
        gamma=g.attitude.lam,
        delta=g.attitude.sigma,
        ks2=g.attitude.ks,
        beta2=g.attitude.beta,
        mu=g.formation.mu,
        k=g.formation.k,
        c=g.formation.c,
        eps=g.formation.eps,
        adapt=g.formation.adapt,
        td_r=g.td_r,
        kp_pos=g.pd_position.kp,
        kd_pos=g.pd_position.kd,
        kp_att=g.pd_attitude.kp,
        kd_att=g.pd_attitude.kd,
        kp_form=g.pd_formation.kp,
        kd_form=g.pd_formation.kd,
        tilt_max=float(lim.max_tilt_rad),
        thrust_min=f.weight * lim.thrust_min_weight,
        thrust_max=f.weight * lim.thrust_max_weight,
        hover_thrust=f.weight.copy(),
        leader_of=f.leader_of,
        ref_of=f.ref_of,
        offset_of=f.offset_of,
        diverge_error=s.metrics.diverge_error_m,
    )


def _tables(s: Scenario, n_ticks: int, outer_dt: float, ahead_s: float = 0.0) -> engine.Tables:
    """The reference and slots at every outer tick, or ahead_s after it (a link's prediction)."""
    t = np.arange(n_ticks, dtype=np.float64) * outer_dt + ahead_s
    ref = s.reference(t)
    off, off_rate = s.formation.offsets(t)
    return engine.Tables(
        ref_pos=np.ascontiguousarray(ref.pos[:, None, :]),
        ref_vel=np.ascontiguousarray(ref.vel[:, None, :]),
        ref_yaw=np.ascontiguousarray(ref.yaw[:, None]),
        ref_yaw_rate=np.ascontiguousarray(ref.yaw_rate[:, None]),
        offset=np.ascontiguousarray(off),
        offset_rate=np.ascontiguousarray(off_rate),
    )


def _state(f: _Fleet) -> engine.State:
    n, nL, nF = f.n, f.nL, f.nF
    z = np.zeros
    return engine.State(
        x=f.x0.copy(),
        pos_int=z((nL, 3)),
        pos_e20=z((nL, 3)),
        pos_res=z((nL, 3)),
        p_hat=z((nF, 3)),
        form_res=z((nF, 3)),
        att_int=z((n, 3)),
        att_e20=z((n, 3)),
        att_res=z((n, 3)),
        td_x1=z((n, 3)),
        td_x2=z((n, 3)),
        eta_d=z((n, 3)),
        u_cmd=z(n),
        tau_cmd=z((n, 3)),
        v_cmd=z((n, 3)),
        a_cmd=z((nF, 3)),
        flags=z(n),
        err=z((n, 3)),
        err_dot=z((n, 3)),
    )


def _record(m: int, n: int) -> engine.Record:
    z = np.zeros
    return engine.Record(
        t=z(m),
        x=z((m, n, 12)),
        err=z((m, n, 3)),
        att_err=z((m, n, 3)),
        eta_d=z((m, n, 3)),
        u=z((m, n)),
        tau=z((m, n, 3)),
        v=z((m, n, 3)),
        flags=z((m, n)),
    )


def attitude_rate_warnings(s: Scenario) -> list[str]:
    """Axes on which the sampled attitude RISE is unstable at the configured rate."""
    ratio = sampled_gain_ratio(
        s.gains.attitude.ks,
        np.asarray(s.airframe.inertia_kg_m2) * s.disturbances.inertia_scale,
        s.rates.attitude_hz,
    )
    out = []
    for axis, r in zip(("roll", "pitch", "yaw"), ratio, strict=True):
        if r > 2.0:
            need = s.rates.attitude_hz * r / 2.0
            out.append(
                f"attitude loop unstable on {axis} at {s.rates.attitude_hz:g} Hz: (Ks2 + 1) dt / J = "
                f"{r:.2f} > 2; it needs more than {need:.0f} Hz"
            )
    return out


def steps_per(rate_hz: float, plant_hz: float) -> int:
    return max(1, round(plant_hz / rate_hz))


def step_grid(s: Scenario, record_hz: float | None) -> tuple[float, int, int, int, int, int]:
    """(plant step h [s], plant steps per outer tick, per attitude tick, per record, plant
    steps in the run, records) of a run; records at most at the outer rate."""
    h = 1.0 / s.rates.plant_hz
    outer_every = steps_per(s.rates.outer_hz, s.rates.plant_hz)
    inner_every = steps_per(s.rates.attitude_hz, s.rates.plant_hz)
    rec_hz = min(record_hz or s.record_hz, s.rates.outer_hz)
    rec_every = outer_every * max(1, round(s.rates.outer_hz / rec_hz))
    n_steps = round(s.duration_s / h)
    return h, outer_every, inner_every, rec_every, n_steps, n_steps // rec_every + 1


def simulate(
    s: Scenario,
    *,
    variations: Sequence[Variation] | None = None,
    record_hz: float | None = None,
    progress: Progress | None = None,
    chunk_s: float = 1.0,
) -> SimResult:
    """Run the scenario (or ``len(variations)`` varied copies of it side by side)."""
    variations = list(variations) if variations else [Variation()]
    fleet = _Fleet(s, variations)
    h, outer_every, inner_every, rec_every, n_steps, n_rec = step_grid(s, record_hz)
    tables = _tables(s, n_steps // outer_every + 2, h * outer_every)
    ctl = _control(s, fleet)
    state = _state(fleet)
    rec = _record(n_rec, fleet.n)
    n_total = n_steps + 1  # one step past the end, so the final state is recorded too

    def run(k0: int, k1: int) -> tuple[int, int, int]:
        return engine.run_steps(  # type: ignore[no-any-return]
            k0, k1, h, outer_every, inner_every, rec_every, ctl, tables, fleet.plant,
            fleet.loads_quad, fleet.loads_point, state, rec, False, *no_link(fleet.n), tables,
            *no_response(fleet.n_quads),
        )  # fmt: skip

    t0 = time.perf_counter()
    run(0, 0)
    compile_s = time.perf_counter() - t0  # compiling, or loading the cached kernels
    status, k_stop, row = engine.OK, n_total, -1
    chunk = max(rec_every, round(chunk_s / h) // rec_every * rec_every)
    wall0 = time.perf_counter()
    if progress is not None:
        progress(0.0, s.duration_s)
    k = 0
    interrupted = False
    try:
        while k < n_total:
            k_end = min(n_total, k + chunk)
            status, k_stop, row = run(k, k_end)
            if progress is not None:
                progress(min(k_end * h, s.duration_s), s.duration_s)
            if status != engine.OK:
                break
            k = k_end
    except KeyboardInterrupt:  # Ctrl-C: keep what was simulated (whole chunks, up to k)
        interrupted = True
    wall = time.perf_counter() - wall0
    if interrupted:
        m = min(n_rec, max(1, k // rec_every))
    else:
        m = n_rec if status == engine.OK else min(n_rec, k_stop // rec_every + 1)
    result = SimResult(
        scenario=s,
        names=fleet.names,
        roles=fleet.roles,
        t=rec.t[:m].copy(),
        x=rec.x[:m].copy(),
        err=rec.err[:m].copy(),
        att_err=rec.att_err[:m].copy(),
        eta_d=rec.eta_d[:m].copy(),
        u=rec.u[:m].copy(),
        tau=rec.tau[:m].copy(),
        v=rec.v[:m].copy(),
        flags=rec.flags[:m].copy(),
        wall_s=wall,
        compile_s=compile_s,
        extras={"n_quads": fleet.n_quads},
    )
    result.interrupted = interrupted
    if status != engine.OK and not interrupted:
        result.diverged = True
        result.diverged_at_s = k_stop * h
        what = (
            "a non-finite state"
            if status == engine.NOT_FINITE
            else (f"an error above {s.metrics.diverge_error_m:g} m")
        )
        result.diverged_reason = f"{fleet.names[row]} diverged at t = {k_stop * h:.3f} s: {what}"
    return result


def sim_progress(stream: TextIO | None = None, quiet: bool = False) -> ProgressLine:
    """The run's progress line (``quadlink.report.progress``): simulated time, share and speed.
    Its clock starts at the first report, after the kernels are loaded."""

    def line(t_sim: float, total: float, wall: float) -> str:
        pct = 100.0 * t_sim / total if total > 0 else 100.0
        speed = t_sim / max(wall, 1e-9)
        return f"  simulating {t_sim:7.1f} / {total:.1f} s  {pct:5.1f} %  {speed:6.1f}x real time"

    return ProgressLine(line, stream=stream, quiet=quiet)
